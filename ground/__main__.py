"""``rhc-ground`` / ``python -m ground``: see :mod:`ground.cli`."""

import sys

from ground.cli import main

if __name__ == "__main__":
    sys.exit(main())
