"""Alarm counts of logs replayed uncalibrated, calibrated without and with the geometry fit.

For every log given: ``mowerwatch calibrate LOG`` (geometry fitted: ``[mower]`` and
``[mower_fit]``), the same calibration with the geometry fit left out (every detector
fitted with the profile's / default geometry, as before issue 8), and no calibration; each
replayed with ``mowerwatch replay LOG --config ... --report ...``. Prints the fitted
geometry and, per run, the combined alarms and the alarms per detector.

    .venv/bin/python scripts/geometry_alarms.py tests/data/real/*.bag

A log is calibrated and replayed on itself (these public bags are short): the figures say
whether the geometry makes the replay worse, not how well a calibration generalises.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path
from unittest import mock

from mowerwatch.calibration import calibrate, write_calibration
from mowerwatch.geometry_fit import GeometryFit


def _no_geometry_fit(logs: object, base: object) -> GeometryFit:
    """A geometry fit that keeps nothing: the base geometry stays in force."""
    from mowerwatch.detectors.common import MowerGeometry

    geo = base if isinstance(base, MowerGeometry) else MowerGeometry()
    return GeometryFit(geometry=geo, estimates={})


def _replay(log: Path, config: Path | None, report: Path) -> dict[str, int]:
    exe = str(Path(sys.executable).with_name("mowerwatch"))
    cmd = [exe, "replay", str(log), "--report", str(report)]
    if config is not None:
        cmd += ["--config", str(config)]
    subprocess.run(cmd, check=True, capture_output=True)
    doc = json.loads(report.read_text())
    out = {"combined": len(doc["alarms"])}
    out.update({name: len(d["alarms"]) for name, d in doc["detectors"].items()})
    return out


def main(paths: list[str]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for p in map(Path, paths):
            fitted = Path(tmp) / f"{p.stem}.toml"
            plain = Path(tmp) / f"{p.stem}_nogeom.toml"
            doc = calibrate([p], strict=False)
            write_calibration(fitted, doc)
            with mock.patch("mowerwatch.calibration.fit_geometry", _no_geometry_fit):
                doc0 = calibrate([p], strict=False)
            doc0.pop("mower_fit", None)
            write_calibration(plain, doc0)
            print(f"== {p.name}")
            fit = doc.get("mower_fit", {})
            for key in ("wheel_radius_m", "track_width_m", "imu_offset_x_m", "imu_offset_y_m"):
                val, se = fit.get(f"{key}_fitted"), fit.get(f"{key}_stderr")
                num = f"{val:.4g} ± {se:.2g} m" if val is not None and se is not None else "-"
                print(f"  {key}: {num}; {fit.get(f'{key}_source')}")
            print(f"  attitude filter tau: {fit.get('attitude_filter_tau_s')} s")
            for label, cfg in (("uncalibrated", None), ("no geometry", plain), ("fitted", fitted)):
                counts = _replay(p, cfg, Path(tmp) / "r.json")
                print(f"  {label:>13}: {counts}")


if __name__ == "__main__":
    main(sys.argv[1:])
