"""``rhc-ground`` / ``python -m rhcflight.ground``: see :mod:`rhcflight.ground.cli`."""

import sys

from rhcflight.ground.cli import main

if __name__ == "__main__":
    sys.exit(main())
