"""``rhc-autopilot`` / ``python -m autopilot``: see :mod:`autopilot.app`."""

import sys

from autopilot.app import main

if __name__ == "__main__":
    sys.exit(main())
