"""Analysis of closed-loop runs: traces, metrics (paper Tables 4-6), tables and figures."""
