"""``rhc-sitl`` / ``python -m rhcflight.sitl``: see :mod:`rhcflight.sitl.app`."""

import sys

from rhcflight.sitl.app import main

if __name__ == "__main__":
    sys.exit(main())
