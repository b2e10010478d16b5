"""``python -m controller``: see :mod:`controller.cli`."""

import sys

from controller.cli import main

if __name__ == "__main__":
    sys.exit(main())
