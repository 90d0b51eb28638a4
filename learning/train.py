"""``python -m learning.train``: see :mod:`learning.training.train`."""

import sys

from learning.training.train import main

if __name__ == "__main__":
    sys.exit(main())
