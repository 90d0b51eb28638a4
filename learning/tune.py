"""``python -m learning.tune``: see :mod:`learning.training.tune`."""

import sys

from learning.training.tune import main

if __name__ == "__main__":
    sys.exit(main())
