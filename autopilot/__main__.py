"""``rhc-autopilot`` / ``python -m rhcflight.autopilot``: see :mod:`rhcflight.autopilot.app`."""

import sys

from rhcflight.autopilot.app import main

if __name__ == "__main__":
    sys.exit(main())
