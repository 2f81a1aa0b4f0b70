"""Building what a replay needs: the source, the detectors (with calibration), properties."""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mowerwatch import __version__
from mowerwatch.config import RESERVED_TABLES, geometry_table, split_detector_table
from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.base import Detector
from mowerwatch.detectors.common import MowerGeometry, SettingValue
from mowerwatch.engine.replay import ReplayResult, missing_inputs, replay
from mowerwatch.errors import ConfigError
from mowerwatch.rates import (
    DEFAULT_RATES_HZ,
    FIT_RATE_KEYS,
    RATE_SETTINGS,
    SampleRate,
    rate_mismatch,
)
from mowerwatch.signals import Group

if TYPE_CHECKING:
    from mowerwatch.sinks.base import Sink
    from mowerwatch.sources.rosbag_source import LogSource


def mower_geometry(
    config: Mapping[str, Any] | None = None, profile: Any | None = None
) -> MowerGeometry:
    """The mower's geometry from one place: the ``[mower]`` table of ``config`` over the topic
    profile's ``wheel_radius_m`` / ``track_width_m`` (when ``profile`` has them) over the
    thesis mower's defaults."""
    base = MowerGeometry()
    if profile is not None and hasattr(profile, "wheel_radius_m"):
        base = MowerGeometry(
            wheel_radius_m=float(profile.wheel_radius_m),
            track_width_m=float(profile.track_width_m),
        )
    return MowerGeometry.from_table(geometry_table(config), base)


def source_profile(source: Any) -> Any | None:
    """The topic profile a log source was read with (None for a simulation or arrays)."""
    mapping = getattr(source, "mapping", None)
    return getattr(mapping, "profile", None)


def source_rates(source: Any) -> dict[Group, SampleRate]:
    """The sample rate of each group a source measured (a log file, a simulation); empty for
    a source that cannot say (a live feed): the detectors then use their configured,
    calibrated or default rates (see :mod:`mowerwatch.rates`)."""
    measure = getattr(source, "sample_rates", None)
    return dict(measure()) if callable(measure) else {}


def rates_in_force(
    cls: type[Detector],
    table: Mapping[str, Any] | None,
    settings: Mapping[str, Any],
    overrides: Mapping[str, SettingValue],
    rates: Mapping[Group, SampleRate],
) -> dict[str, SampleRate]:
    """The rate of each rate setting of ``cls`` and where it came from (the order of
    :mod:`mowerwatch.rates`): its table's setting, an override, the source's measured rate,
    the rate its calibration ``table`` was fitted at, else the reference mower's default."""
    out: dict[str, SampleRate] = {}
    known = cls.settings_type.names()
    for key, group in RATE_SETTINGS.items():
        if key not in known:
            continue
        fitted = (table or {}).get(FIT_RATE_KEYS[key])
        if key in settings:
            use = SampleRate(float(settings[key]), "config", f"[{cls.name}] {key}")
        elif key in overrides:
            use = SampleRate(float(overrides[key]), "config", "override")
        elif group in rates:
            use = rates[group]
        elif isinstance(fitted, (int, float)) and not isinstance(fitted, bool) and fitted > 0:
            use = SampleRate(float(fitted), "calibration", f"[{cls.name}] {FIT_RATE_KEYS[key]}")
        else:
            use = SampleRate(DEFAULT_RATES_HZ[group], "default", "simulated reference mower")
        out[key] = use
    return out


def rate_problems(
    cls: type[Detector], table: Mapping[str, Any] | None, use: Mapping[str, SampleRate]
) -> list[str]:
    """One line per rate in force that differs (by more than
    :data:`~mowerwatch.rates.RATE_MISMATCH`) from the rate the calibration was fitted at."""
    out = []
    for key, rate in use.items():
        fitted = (table or {}).get(FIT_RATE_KEYS[key])
        if isinstance(fitted, (int, float)) and fitted > 0 and rate_mismatch(rate.hz, fitted):
            out.append(
                f"{cls.name}: calibrated with {RATE_SETTINGS[key].value} at {float(fitted):g} Hz "
                f"but runs at {rate.describe()}; recalibrate on logs at this rate"
            )
    return out


def make_detectors(
    available: Mapping[Group, tuple[str, ...]],
    config: Mapping[str, Any] | None = None,
    names: Sequence[str] | None = None,
    *,
    geometry: MowerGeometry | None = None,
    profile: Any | None = None,
    overrides: Mapping[str, SettingValue] | None = None,
    rates: Mapping[Group, SampleRate] | None = None,
) -> tuple[list[Detector], dict[str, str]]:
    """The one place detectors are built: every registered one (or ``names``) with its
    settings and calibration from its ``config`` table and the mower's ``geometry`` (None:
    :func:`mower_geometry` of ``config`` and the topic ``profile``, e.g.
    :func:`source_profile` of the source). Those whose inputs the source lacks are skipped
    with a reason.

    ``overrides`` (e.g. the thesis test ``{"evaluation": "gaussian", "alpha": 0.05}``) are
    given to every detector whose settings have those keys, under its own table's settings
    (a tuned table keeps the evaluation it was tuned with). Bad or unknown keys raise
    ConfigError.

    ``rates``: each group's sample rate as the source measured it (:func:`source_rates`);
    a detector's ``imu_rate_hz`` / ``wheel_rate_hz`` not set in its table take it (rule in
    :mod:`mowerwatch.rates`). What each detector got is in its ``rates`` attribute; a rate
    far from the one its calibration was fitted at is in its ``rate_warnings``, and a
    detector whose model orders are in samples (``orders_in_samples``) is skipped then.
    """
    config = config or {}
    wanted = list(names) if names else list(REGISTRY)
    unknown = [n for n in wanted if n not in REGISTRY]
    if unknown:
        raise ConfigError(
            f"unknown detector {', '.join(unknown)}; known: {', '.join(sorted(REGISTRY))}"
        )
    reserved = RESERVED_TABLES
    stray = [k for k in config if k not in REGISTRY and k not in reserved]
    if stray:
        raise ConfigError(
            f"unknown table [{'], ['.join(stray)}] in the config; known: "
            + ", ".join([*reserved, *sorted(REGISTRY)])
        )
    if geometry is None:
        geometry = mower_geometry(config, profile)
    active: list[Detector] = []
    skipped: dict[str, str] = {}
    for name in wanted:
        cls = REGISTRY[name]
        missing = missing_inputs(cls, dict(available))
        if missing:
            skipped[name] = "missing input " + ", ".join(missing)
            continue
        table, settings = split_detector_table(config.get(name), name)
        known = cls.settings_type.names()
        kwargs: dict[str, Any] = {k: v for k, v in (overrides or {}).items() if k in known}
        kwargs.update(settings)
        use = rates_in_force(cls, table, settings, overrides or {}, rates or {})
        kwargs.update({k: r.hz for k, r in use.items()})
        problems = rate_problems(cls, table, use)
        if problems and cls.orders_in_samples and table is not None:
            skipped[name] = problems[0] + " (its model orders are in samples)"
            continue
        try:
            det = cls(calibration=table, geometry=geometry, **kwargs)
        except (TypeError, ValueError, KeyError) as err:
            raise ConfigError(f"bad settings for detector {name}: {err}") from err
        det.rates = use
        det.rate_warnings = problems
        active.append(det)
    return active, skipped


def rate_summary(detectors: Sequence[Detector]) -> list[str]:
    """Summary lines for the rates the detectors run at, when any differs from the
    reference mower's defaults (180 Hz IMU, 18 Hz wheels): one line per distinct rate, with
    where it came from and which detectors use it."""
    users: dict[tuple[str, SampleRate], list[str]] = {}
    differs = False
    for det in detectors:
        for key, rate in getattr(det, "rates", {}).items():
            group = RATE_SETTINGS[key]
            differs |= rate.hz != DEFAULT_RATES_HZ[group]
            users.setdefault((group.value, rate), []).append(det.name)
    if not differs:
        return []
    return [
        "sample rates differ from the reference mower's (imu 180 Hz, wheels 18 Hz); "
        "the detectors run at:",
        *(
            f"  {group} {rate.describe()}: {', '.join(names)}"
            for (group, rate), names in users.items()
        ),
    ]


def recording_properties(
    *,
    input_name: str,
    sha256: str | None,
    profile: str,
    detectors: Sequence[Detector],
    skipped: Mapping[str, str],
    config_path: Path | None = None,
) -> dict[str, str]:
    """Flat string properties stored in the recording: every detector's settings and
    calibrated parameters as ``detector.<name>.<key>``, their units as
    ``detector.<name>.units.<key>``."""
    props = {
        "tool": "mowerwatch",
        "tool_version": __version__,
        "input_file": input_name,
        "input_sha256": sha256 or "",
        "profile": profile,
        "config": str(config_path) if config_path else "",
        "detectors": ",".join(d.name for d in detectors),
    }
    for det in detectors:
        for key, value in det.settings().items():
            props[f"detector.{det.name}.{key}"] = str(value)
        for key, rate in getattr(det, "rates", {}).items():
            props[f"detector.{det.name}.{key}_source"] = rate.source
            props[f"detector.{det.name}.{key}_detail"] = rate.detail
        for key, unit in det.setting_units().items():
            props[f"detector.{det.name}.units.{key}"] = unit
    for name, why in skipped.items():
        props[f"detector.{name}.skipped"] = why
    return props


RECORDING_ID_NAMESPACE = uuid.UUID("6d6f7765-7277-6174-6368-2e7265636f72")
"""uuid5 namespace of recording ids (fixed: the same run gives the same id)."""


def recording_id(properties: Mapping[str, str]) -> str:
    """A recording id that is a function of the run: tool version, input sha256, profile,
    config and every setting (all in ``properties``). Two replays of one log with the same
    settings get the same id, so their recordings can be compared."""
    text = "\n".join(f"{k}={properties[k]}" for k in sorted(properties))
    return str(uuid.uuid5(RECORDING_ID_NAMESPACE, text))


# ---------------------------------------------------------------------------------------------
# A replay of a log file, assembled as ``mowerwatch replay`` does it (for apps such as clip)


@dataclass
class LogReplay:
    """Everything a replay of one log file needs, built by :func:`prepare_log_replay`:
    the opened source, the detectors with their calibration, the skipped ones, the log's
    sha256 and the recording properties. :meth:`run` replays it once."""

    path: Path
    source: LogSource
    detectors: list[Detector]
    skipped: dict[str, str]
    sha256: str
    properties: dict[str, str]

    def run(self, sink: Sink | None = None, **kwargs: Any) -> ReplayResult:
        """Replay the source through the detectors into ``sink`` (see
        :func:`mowerwatch.engine.replay.replay` for ``kwargs``)."""
        return replay(
            self.source,
            self.detectors,
            sink,
            properties=self.properties,
            skipped=self.skipped,
            **kwargs,
        )


def prepare_log_replay(
    path: Path,
    *,
    profile: str | Path | None = None,
    config: Mapping[str, Any] | None = None,
    config_path: Path | None = None,
    names: Sequence[str] | None = None,
    salvage: bool = False,
) -> LogReplay:
    """Open ``path`` with ``profile`` and build its detectors from ``config`` (the steps of
    ``mowerwatch replay LOG``), with the IMU turned by the config's ``[imu_mount]`` when it
    says ``apply`` (the rows the detectors were calibrated on). Raises LogReadError /
    ProfileError / ConfigError."""
    from mowerwatch.engine.replay import file_sha256
    from mowerwatch.sources.mounting import apply_config_mount
    from mowerwatch.sources.rosbag_source import open_log

    source = open_log(Path(path), profile, salvage=salvage)
    try:
        apply_config_mount(source, config)
        detectors, skipped = make_detectors(
            source.available,
            config,
            names,
            profile=source_profile(source),
            rates=source_rates(source),
        )
    except BaseException:
        source.raw.close()
        raise
    sha = file_sha256(Path(path))
    props = recording_properties(
        input_name=Path(path).name,
        sha256=sha,
        profile=source.profile_name,
        detectors=detectors,
        skipped=skipped,
        config_path=config_path,
    )
    return LogReplay(Path(path), source, detectors, skipped, sha, props)
