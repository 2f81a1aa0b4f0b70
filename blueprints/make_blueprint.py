"""Regenerate ``blueprints/default.rbl``: the default layout for the ``default`` profile
(every IMU, wheel and command field) and the standard detectors.

Run from the repository root::

    .venv/bin/python blueprints/make_blueprint.py [OUT.rbl]

The same layout is built in code and embedded in every recording by
:class:`mowerwatch.sinks.rerun_sink.RerunSink`; this file is for opening an older ``.rrd``
with the current layout (``rerun recording.rrd blueprints/default.rbl``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from mowerwatch.signals import GROUP_FIELDS
from mowerwatch.sinks.base import DetectorInfo
from mowerwatch.sinks.rerun_sink import save_blueprint

# Residual/statistic names only label the series; the views select entities by wildcard
# (/detectors/<name>/residual/**), so the layout does not depend on them.
STANDARD_DETECTORS: list[DetectorInfo] = [
    DetectorInfo(
        name="standstill",
        title="Standstill",
        residuals=("accel_dev_m_s2", "speed_dev_rad_s"),
        statistics=("glr",),
    ),
    DetectorInfo(
        name="pitch_current_static",
        title="Static pitch-current residual",
        residuals=("current_a",),
        statistics=("abs_z",),
    ),
]

DEFAULT_OUT = Path(__file__).resolve().parent / "default.rbl"


def main(argv: list[str]) -> None:
    """Write the blueprint to ``argv[0]`` (default ``blueprints/default.rbl``)."""
    out = Path(argv[0]) if argv else DEFAULT_OUT
    save_blueprint(out, dict(GROUP_FIELDS), STANDARD_DETECTORS)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
