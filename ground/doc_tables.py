"""The generated blocks of the docs: the parameter table (``docs/mavlink.md``) and the settings
reference (``docs/settings.md``), each written from its one declaration.

``python -m rhcflight.ground.doc_tables`` (``make docs``) rewrites them in place; ``--check``
exits 1 naming the stale file (``tests/test_params.py`` keeps them current).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rhcflight.autopilot.params import markdown_table as param_table
from rhcflight.common.knobs import markdown_table as knob_table
from rhcflight.common.settings import SECTIONS

__all__ = ["BLOCKS", "generated", "stale", "main"]

DOCS = Path(__file__).resolve().parent.parent / "docs"
#: file -> (the block's name in its markers, what generates it)
BLOCKS = {
    "mavlink.md": ("parameters", param_table),
    "settings.md": ("settings", lambda: knob_table(SECTIONS).rstrip("\n")),
}


def _span(text: str, name: str, path: Path) -> tuple[int, int]:
    try:
        begin = text.index("-->\n", text.index(f"<!-- {name}:")) + 4
        end = text.index(f"<!-- end of {name} -->")
    except ValueError:
        raise ValueError(f"{path}: no '<!-- {name}: ... -->' ... '<!-- end of {name} -->' markers") from None
    return begin, end


def generated(path: Path) -> str:
    """``path``'s text with its block as generated now."""
    name, make = BLOCKS[path.name]
    text = path.read_text()
    begin, end = _span(text, name, path)
    return text[:begin] + make() + "\n" + text[end:]


def stale(docs: Path = DOCS) -> list[Path]:
    """The documents whose generated block differs from the declarations."""
    return [docs / f for f in BLOCKS if (docs / f).read_text() != generated(docs / f)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rhcflight.ground.doc_tables", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a block is stale")
    args = ap.parse_args(argv)
    old = stale()
    if args.check:
        for p in old:
            print(f"{p}: stale; run make docs", file=sys.stderr)
        return 1 if old else 0
    for p in old:
        p.write_text(generated(p))
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
