"""``python -m learning.evaluation``: see :mod:`learning.training.evaluation`."""

import sys

from learning.training.evaluation import main

if __name__ == "__main__":
    sys.exit(main())
