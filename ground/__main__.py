"""`rhc-ground` / `python -m ground`: not built yet (see the open issues)."""

import sys


def main(argv=None) -> int:
    print("rhc-ground: not yet: this process is built by a later issue; use rhc-sim for one-process flights",
          file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
