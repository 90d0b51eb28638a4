"""Test-wide settings: one torch thread per process.

Tests that train an agent are ~30x slower when torch spreads tiny networks over cores that
other processes (pytest-xdist workers, a training run) already use.
"""

import torch

torch.set_num_threads(1)
