"""``python -m learning.sweep``: see :mod:`learning.training.sweep`."""

import sys

from learning.training.sweep import main

if __name__ == "__main__":
    sys.exit(main())
