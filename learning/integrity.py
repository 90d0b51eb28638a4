"""``python -m learning.integrity``: see :mod:`learning.deploy.integrity`."""

import sys

from learning.deploy.integrity import main

if __name__ == "__main__":
    sys.exit(main())
