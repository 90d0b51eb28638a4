"""``python -m learning.export``: see :mod:`learning.deploy.export`."""

import sys

from learning.deploy.export import main

if __name__ == "__main__":
    sys.exit(main())
