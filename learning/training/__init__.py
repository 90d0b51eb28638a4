"""Training runs: the loop, the run folder, evaluation, learning curves, sweeps and tuning.

Each command of :mod:`learning` (``python -m learning.train`` and the others) is a thin
entry point over one module here.
"""
