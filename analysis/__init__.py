"""Analysis of closed-loop runs: traces, metrics (Alcayaga et al. 2025, Tables 4-6), tables
and figures."""
