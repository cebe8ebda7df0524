"""``rhc-sitl`` / ``python -m sitl``: see :mod:`sitl.app`."""

import sys

from sitl.app import main

if __name__ == "__main__":
    sys.exit(main())
