"""The settings reference of docs/detectors.md, generated from the detectors' settings
dataclasses (so the page cannot drift from the code; tests/detectors/test_detector_contract.py
checks it).

Usage: ``python scripts/settings_reference.py`` prints the block; ``--write`` replaces the
block between the markers in docs/detectors.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.common import MowerGeometry, settings_markdown

DOC = Path(__file__).resolve().parent.parent / "docs" / "detectors.md"
BEGIN = "<!-- settings-reference:begin (scripts/settings_reference.py --write) -->"
END = "<!-- settings-reference:end -->"


def reference() -> str:
    """The generated markdown block, markers included."""
    parts = [BEGIN, ""]
    defaults = ", ".join(f"`{n}` {str(c.in_combined).lower()}" for n, c in REGISTRY.items())
    parts += [
        "**Every detector table** (`Settings`)",
        "",
        "| setting | default | unit | allowed |",
        "|---|---|---|---|",
        f"| `in_combined` | the detector's own ({defaults}) | - | true or false (or left out) |",
        "",
    ]
    for name, cls in REGISTRY.items():
        parts += [
            f"**`[{name}]`** (`{cls.settings_type.__name__}`, warm-up {cls.warmup_s:g} s)",
            "",
            settings_markdown(cls.settings_type),
        ]
    geo = MowerGeometry()
    parts += ["**`[mower]`** (`MowerGeometry`)", "", "| key | default | unit |", "|---|---|---|"]
    parts += [f"| `{k}` | `{v!r}` | m |" for k, v in geo.to_dict().items()]
    parts += ["", END]
    return "\n".join(parts) + "\n"


def main(argv: list[str]) -> int:
    block = reference()
    if "--write" not in argv:
        sys.stdout.write(block)
        return 0
    text = DOC.read_text(encoding="utf-8")
    lo, hi = text.index(BEGIN), text.index(END) + len(END) + 1
    DOC.write_text(text[:lo] + block + text[hi:], encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
