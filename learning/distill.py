"""``python -m learning.distill``: see :mod:`learning.training.distill`."""

import sys

from learning.training.distill import main

if __name__ == "__main__":
    sys.exit(main())
