"""``mowerwatch calibrate``: fit every detector's parameters from fault-free logs."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from mowerwatch.cli import guarded
from mowerwatch.errors import CalibrationError

START_HELP = "Use each log only from this many seconds after its first message."
END_HELP = "Use each log only up to this many seconds after its first message."


def _geometry_lines(doc: dict[str, dict[str, object]]) -> list[str]:
    """The fitted geometry (``[mower]`` with the standard errors of ``[mower_fit]``) and what
    was not estimated, with why."""
    from mowerwatch.config import MOWER_FIT_TABLE, MOWER_TABLE

    mower, fit = doc.get(MOWER_TABLE, {}), doc.get(MOWER_FIT_TABLE, {})
    parts = []
    for key, value in mower.items():
        se = fit.get(f"{key}_stderr")
        se_txt = f" ± {se:.2g}" if isinstance(se, float) else ""
        if isinstance(value, float):
            parts.append(f"{key}={value:.4g}{se_txt} m")
    lines = ["  mower geometry: " + (", ".join(parts) if parts else "nothing estimated")]
    for key, value in fit.items():
        if key.endswith("_source") and isinstance(value, str) and value.startswith("not "):
            lines.append(f"    {key.removesuffix('_source')}: {value}")
    return lines


def _summary_lines(doc: dict[str, dict[str, object]]) -> list[str]:
    """One line per fitted detector: its parameters with units and standard errors; the
    geometry first."""
    from mowerwatch.config import MOWER_FIT_TABLE, MOWER_TABLE

    lines = _geometry_lines(doc) if MOWER_FIT_TABLE in doc else []
    for name, table in doc.items():
        if name in ("meta", MOWER_TABLE, MOWER_FIT_TABLE):
            continue
        parts = []
        for key, value in table.items():
            if key.endswith(("_unit", "_stderr", "_source")) or not isinstance(value, float):
                continue
            unit = table.get(f"{key}_unit", "")
            se = table.get(f"{key}_stderr")
            se_txt = f" ± {se:.3g}" if isinstance(se, float) and se == se else ""
            unit_txt = f" {unit}" if unit and unit != "1" else ""
            parts.append(f"{key}={value:.4g}{se_txt}{unit_txt}")
        n = table.get("n_samples")
        lines.append(f"  {name}: " + ", ".join(parts[:4]) + (f" (n={n})" if n else ""))
    return lines


def _lone_peak_lines(doc: dict[str, dict[str, object]]) -> list[str]:
    """A warning per threshold that rests on one excursion of the calibration logs (a
    ``*_source`` saying so, :func:`mowerwatch.detectors.odometry.lone_peak_source`: the place
    to look at, and what it costs)."""
    from mowerwatch.detectors.odometry import LONE_PEAK_TEXT

    lines = []
    for name, table in doc.items():
        for key, value in table.items():
            if (
                key.endswith("_source")
                and isinstance(value, str)
                and value.startswith(LONE_PEAK_TEXT)
            ):
                peak = key.removesuffix("_source")
                lines.append(f"  warning: {name}.{peak} = {table.get(peak)!s:.6}: {value}")
    return lines


def _envelope_lines(doc: dict[str, dict[str, object]]) -> list[str]:
    """What ``odometry_kf``'s calibration logs covered (:mod:`mowerwatch.detectors.envelope`),
    and a warning per motion mode they did not hold."""
    from mowerwatch.detectors.envelope import Envelope
    from mowerwatch.detectors.odometry import MODES

    table = doc.get("odometry_kf")
    if not table:
        return []
    env = Envelope.from_table({k: v for k, v in table.items() if isinstance(v, float | int)}, MODES)
    if env is None:
        return []
    rate = table.get("fit_wheel_rate_hz")
    rate_hz = float(rate) if isinstance(rate, float | int) else 18.0
    lines = [f"  odometry_kf covered: {env.describe(rate_hz)}"]
    lines += [
        f"  warning: odometry_kf: the logs hold no {mode} (fewer than 10 wheel samples): "
        f"its {mode} thresholds are the simulated reference mower's, and replay says how "
        "long a log spends there"
        for mode in env.missing_modes(rate_hz)
    ]
    return lines


def _climb_gate_line(doc: dict[str, dict[str, object]]) -> list[str]:
    """``odometry_kf``'s climb gate as calibrated (docs/detectors.md, ``odometry_kf``): the
    current it holds the test at, or that the logs had no wheel currents."""
    from mowerwatch.config import split_detector_table
    from mowerwatch.detectors.odometry import OdometryKalmanCalibration, OdometryKalmanSettings

    table = doc.get("odometry_kf")
    if not table or "drive_current_p999_a" not in table:
        return []
    cal, settings = split_detector_table(dict(table), "odometry_kf")
    cfg = OdometryKalmanSettings.build("odometry_kf", settings)
    p999 = OdometryKalmanCalibration.from_table(cal).drive_current_p999_a
    if p999 <= 0:
        return ["  odometry_kf climb gate: off (the logs hold no wheel currents)"]
    factor = cfg.climb_gate_current_factor
    if factor <= 0:
        return [
            f"  odometry_kf climb gate: off (climb_gate_current_factor = 0; with 1 it would "
            f"hold the test at >= {p999:.3g} A on a steady climb, docs/detectors.md)"
        ]
    grade_deg = math.degrees(math.asin(min(cfg.climb_gate_grade, 1.0)))
    return [
        f"  odometry_kf climb gate: no test while a wheel draws >= {factor * p999:.3g} A "
        f"({factor:g} x the logs' 99.9th percentile while driving) on a climb of >= "
        f"{grade_deg:.1f} deg held steady (the body pitched < {cfg.climb_gate_pitch_rad} rad "
        f"in {cfg.climb_gate_window_s} s)"
    ]


def register(app: typer.Typer) -> None:
    """Add the ``calibrate`` command."""

    @app.command(
        "calibrate",
        help=(
            "Fit every detector's parameters from fault-free logs of one mower and write "
            "them, with units and fit quality, to a TOML file for `replay --config`.\n\n"
            "The logs need standing periods (no drive command for a few seconds) and "
            "straight driving of at least 5 s, ideally over slopes; turns and speed changes "
            "let it also fit the wheel radius, the track and the IMU's lever arm from the "
            "rear axle ([mower], standard errors in [mower_fit]), which replay applies. "
            "Every detector whose inputs the logs carry is fitted; the others are listed "
            "with the reason. It fails only when nothing can be fitted (or, with --strict, "
            "when anything cannot).\n\n"
            "Examples:\n\n"
            "  mowerwatch calibrate lawn1.bag lawn2.mcap --out mower.toml --mass 11\n\n"
            "  mowerwatch calibrate field.bag --end 300 --out mower.toml   # hold out the rest\n\n"
            "  mowerwatch calibrate lawn.bag --set odometry_kf.climb_gate_current_factor=1"
        ),
    )
    @guarded
    def calibrate_cmd(
        logs: list[Path] = typer.Argument(..., metavar="LOG", help="Fault-free logs of one mower."),
        out: Path = typer.Option(Path("mower.toml"), "--out", help="Calibration file to write."),
        profile: str | None = typer.Option(
            None, "--profile", help="Topic profile: default, openmower, auto, or a TOML file."
        ),
        mass: float | None = typer.Option(
            None, "--mass", help="Mower mass, kg (default: the detectors' own default, 11 kg)."
        ),
        partial: bool = typer.Option(
            False, "--partial", help="Write what could be fitted (the default; kept for scripts)."
        ),
        strict: bool = typer.Option(
            False, "--strict", help="Fail when any detector cannot be fitted."
        ),
        start: float | None = typer.Option(None, "--start", metavar="S", help=START_HELP),
        end: float | None = typer.Option(None, "--end", metavar="S", help=END_HELP),
        set_: list[str] = typer.Option(
            [],
            "--set",
            metavar="DETECTOR.KEY=VALUE",
            help="A detector setting to fit with and write into its table (repeatable), "
            "e.g. odometry_kf.climb_gate_current_factor=1.",
        ),
    ) -> None:
        from mowerwatch.calibration import calibrate, fit_takes_settings, write_calibration
        from mowerwatch.config import parse_setting
        from mowerwatch.outputs import check_outputs

        if mass is not None and not mass > 0:
            raise CalibrationError(f"--mass must be > 0 kg, got {mass}")
        settings: dict[str, dict[str, object]] = {}
        for item in set_:
            name, key, value = parse_setting(item)
            settings.setdefault(name, {})[key] = value
        check_outputs(logs, {"--out": out})
        doc = calibrate(
            logs,
            profile,
            mass,
            strict=strict and not partial,
            time_range_s=(start, end),
            settings=settings,
        )
        write_calibration(out, doc)
        fitted = [k for k in doc if k not in ("meta", "mower", "mower_fit", "imu_mount")]
        typer.echo(f"wrote {out} ({len(fitted)} detector(s) calibrated from {len(logs)} log(s))")
        rates = doc["meta"].get("sample_rates_hz") or {}
        if isinstance(rates, dict) and rates:
            typer.echo(
                "  fitted at the logs' sample rates: "
                + ", ".join(f"{g} {hz:g} Hz" for g, hz in rates.items())
            )
        for line in _summary_lines(doc):
            typer.echo(line)
        for line in doc["meta"].get("not_calibrated", []):
            typer.echo(f"  not calibrated: {line}")
        for line in doc["meta"].get("split_at_gaps", []):
            typer.echo(f"  data gaps: {line}")
        for name, values in settings.items():
            if name not in doc:
                where = "not written: the detector was not calibrated"
            elif fit_takes_settings(name):
                where = "fitted with it and written to its table"
            else:
                where = "written to its table (its fit does not depend on it)"
            for key, value in values.items():
                typer.echo(f"  setting {name}.{key} = {value!r}: {where}")
        for line in _envelope_lines(doc) + _climb_gate_line(doc) + _lone_peak_lines(doc):
            typer.echo(line)
