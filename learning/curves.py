"""``python -m learning.curves``: see :mod:`learning.training.curves`."""

import sys

from learning.training.curves import main

if __name__ == "__main__":
    sys.exit(main())
