"""Profiles: which topic and field of a log gives which mowerwatch signal, in which unit.

A :class:`Profile` is a list of :class:`TopicMap` entries. Each entry names one topic (with
alternatives), the message type it must have, the :class:`~mowerwatch.signals.Group` it feeds,
and per signal a :class:`FieldMap`: a field path inside the message plus a linear conversion
into SI, ``value_si = raw * scale + offset``.

Field paths (the same syntax in Python and in profile TOML files):

* ``linear_acceleration.x`` -- attribute path;
* ``orientation_covariance[0]`` -- integer index into an array field;
* ``velocity[left_wheel]`` -- a JointState-style array indexed **by joint name**: the position
  of ``left_wheel`` in the message's ``name`` list, looked up per message (never by position).

Pseudo signals of the wheels group, :data:`BODY_LINEAR` (body forward speed, m/s) and
:data:`BODY_ANGULAR` (body yaw rate, rad/s), are turned into wheel angular speeds with the
profile's wheel radius ``r`` and track width ``d`` (differential drive, derived, documented as
such in ``info``)::

    speed_left_rad_s  = (v - yaw_rate * d / 2) / r
    speed_right_rad_s = (v + yaw_rate * d / 2) / r

Pseudo signals :data:`POSITION_LEFT` / :data:`POSITION_RIGHT` (wheel angles, rad; a JointState
with positions only) are turned into wheel angular speeds by backward differences over the
sample time, ``speed = (p[k] - p[k-1]) / (t[k] - t[k-1])``, carried across chunks; the first
message of the topic gives no speed and is rejected as ``first_position``, a message whose
time does not advance as ``position_not_advancing``.

Several topics may feed one group (OpenMower's left and right ESC): the messages of one cycle
(one per topic, received within 10 ms) then form one row, stamped with the cycle's last message
(:class:`~mowerwatch.sources.decode.GroupAssembler`); the columns a message does not carry hold
the latest value of their own topic (NaN until that topic has been seen once).

Time stamp rule (every profile): ``t_ns`` is ``header.stamp`` when the message has a header and
the stamp is non-zero, else the log (receive) time of the message.

Rejection rule: a message whose mapped field cannot be read (joint name missing: reason
``missing_joint``; array too short or field absent: ``missing_field``) or whose converted value is
not finite (``non_finite``) gives no row. Fields blanked by an ``unavailable_when`` rule are NaN
on purpose and do not count as non-finite.

Built-in profiles: ``default``, ``openmower``; ``auto`` detects the layout from message types
(see :func:`auto_profile`). User profiles are TOML files (schema in ``docs/profiles.md``).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mowerwatch.errors import ProfileError
from mowerwatch.signals import GROUP_FIELDS, TRACK_WIDTH_M, WHEEL_RADIUS_M, Group

BODY_LINEAR = "body_linear_m_s"
"""Pseudo signal (wheels group): body forward speed in m/s, converted to wheel speeds."""
BODY_ANGULAR = "body_angular_rad_s"
"""Pseudo signal (wheels group): body yaw rate in rad/s, converted to wheel speeds."""
BODY_FIELDS = (BODY_LINEAR, BODY_ANGULAR)
POSITION_LEFT = "position_left_rad"
"""Pseudo signal (wheels group): left wheel angle in rad, differentiated into its speed."""
POSITION_RIGHT = "position_right_rad"
"""Pseudo signal (wheels group): right wheel angle in rad, differentiated into its speed."""
POSITION_FIELDS = (POSITION_LEFT, POSITION_RIGHT)

IMU_TYPE = "sensor_msgs/msg/Imu"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
TWIST_TYPE = "geometry_msgs/msg/Twist"
TWIST_STAMPED_TYPE = "geometry_msgs/msg/TwistStamped"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
ESC_STATUS_TYPE = "mower_msgs/msg/ESCStatus"

OPENMOWER_MOTOR_REV_PER_WHEEL_REV = 1.0
"""Motor revolutions per wheel revolution assumed by the ``openmower`` profile for the ESC
``rpm`` field (1.0: the ESC reports wheel rpm). Override with a TOML profile if your ESC
reports motor rpm behind a gearbox."""
OPENMOWER_RIGHT_SIGN = 1.0
"""Sign applied to the right ESC's ``rpm`` by the ``openmower`` profile (+1: both ESCs report
forward motion as positive rpm, as OpenMower's ``mower_comms`` publishes them)."""
RPM_TO_RAD_S = 2.0 * math.pi / 60.0
"""Revolutions per minute to rad/s."""

_PATH_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*(\[[^\[\]]+\])?$")


def normalize_msgtype(msgtype: str) -> str:
    """``sensor_msgs/Imu`` -> ``sensor_msgs/msg/Imu`` (the spelling rosbags uses)."""
    parts = msgtype.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return msgtype.strip()


def normalize_topic(topic: str) -> str:
    """Topic name with exactly one leading slash (profiles match with or without it)."""
    return "/" + topic.strip().lstrip("/")


@dataclass(frozen=True)
class FieldMap:
    """One signal taken from one message field: ``value_si = raw * scale + offset``."""

    signal: str
    path: str
    scale: float = 1.0
    offset: float = 0.0

    @property
    def attr(self) -> str:
        """The attribute path without an index (``velocity`` of ``velocity[left_wheel]``)."""
        return self.path.split("[", 1)[0]

    @property
    def index(self) -> int | str | None:
        """Integer index, joint name, or None when the path has no ``[...]``."""
        if "[" not in self.path:
            return None
        inner = self.path.split("[", 1)[1].rstrip("]").strip()
        return int(inner) if re.fullmatch(r"-?\d+", inner) else inner


@dataclass(frozen=True)
class UnavailableRule:
    """Blank ``signals`` to NaN in rows where field ``path`` equals ``equals``; when the first
    message of the topic meets the rule, the signals are also left out of ``available``."""

    path: str
    equals: float
    signals: tuple[str, ...]


@dataclass(frozen=True)
class TopicMap:
    """One topic feeding one group.

    ``topics``: alternative names, the first present in the log wins (leading slash optional).
    ``msgtype``: required message type (``pkg/msg/Name``). ``required``: a log without any of the
    names fails the mapping. ``use_header_stamp``: apply the header stamp rule (off: always
    log time). ``note``: shown by ``mowerwatch info`` (e.g. "derived from odometry").
    """

    group: Group
    topics: tuple[str, ...]
    msgtype: str
    fields: tuple[FieldMap, ...]
    required: bool = True
    unavailable_when: tuple[UnavailableRule, ...] = ()
    use_header_stamp: bool = True
    note: str = ""

    @property
    def signals(self) -> tuple[str, ...]:
        """Group fields this entry provides (body pseudo signals become wheel speeds)."""
        out: list[str] = []
        for fm in self.fields:
            if fm.signal in POSITION_FIELDS:
                out.append(
                    "speed_left_rad_s" if fm.signal == POSITION_LEFT else "speed_right_rad_s"
                )
            elif fm.signal in BODY_FIELDS:
                for name in ("speed_left_rad_s", "speed_right_rad_s"):
                    if name not in out:
                        out.append(name)
            else:
                out.append(fm.signal)
        return tuple(out)

    @property
    def derives_wheel_speed(self) -> bool:
        """True when wheel speeds are computed from a body twist."""
        return any(fm.signal in BODY_FIELDS for fm in self.fields)

    @property
    def differentiates_position(self) -> bool:
        """True when wheel speeds are backward differences of wheel positions."""
        return any(fm.signal in POSITION_FIELDS for fm in self.fields)


@dataclass(frozen=True)
class Profile:
    """A complete topic-to-signal mapping; see the module docstring for the rules."""

    name: str
    description: str
    topics: tuple[TopicMap, ...]
    wheel_radius_m: float = WHEEL_RADIUS_M
    track_width_m: float = TRACK_WIDTH_M
    source: str = "built-in"
    """Where it came from: ``built-in``, ``auto`` or the TOML file path."""

    def __post_init__(self) -> None:
        _validate(self)


@dataclass(frozen=True)
class ResolvedTopic:
    """A :class:`TopicMap` bound to the topic name actually found in a log."""

    spec: TopicMap
    topic: str
    msgtype: str


@dataclass
class ProfileMatch:
    """The result of matching a profile to a log's topics."""

    profile: Profile
    resolved: list[ResolvedTopic] = field(default_factory=list)
    missing_optional: list[TopicMap] = field(default_factory=list)


def _validate(profile: Profile) -> None:
    if not profile.topics:
        raise ProfileError(f"profile {profile.name!r} maps no topics")
    if profile.wheel_radius_m <= 0 or profile.track_width_m <= 0:
        raise ProfileError(
            f"profile {profile.name!r}: wheel_radius_m and track_width_m must be > 0"
        )
    seen: dict[str, str] = {}
    for tm in profile.topics:
        allowed = set(GROUP_FIELDS[tm.group])
        if tm.group is Group.WHEELS:
            allowed |= set(BODY_FIELDS) | set(POSITION_FIELDS)
        if not tm.topics:
            raise ProfileError(
                f"profile {profile.name!r}: an entry of group {tm.group} has no topic"
            )
        names = [fm.signal for fm in tm.fields]
        if not names:
            raise ProfileError(f"profile {profile.name!r}: topic {tm.topics[0]} maps no fields")
        for fm in tm.fields:
            if fm.signal not in allowed:
                raise ProfileError(
                    f"profile {profile.name!r}: {fm.signal!r} is not a field of group "
                    f"{tm.group} (allowed: {', '.join(sorted(allowed))})"
                )
            if not _PATH_RE.match(fm.path):
                raise ProfileError(f"profile {profile.name!r}: bad field path {fm.path!r}")
            if not math.isfinite(fm.scale) or not math.isfinite(fm.offset):
                raise ProfileError(
                    f"profile {profile.name!r}: scale/offset of {fm.signal} not finite"
                )
        if any(b in names for b in BODY_FIELDS) and not all(b in names for b in BODY_FIELDS):
            raise ProfileError(
                f"profile {profile.name!r}: {BODY_LINEAR} and {BODY_ANGULAR} go together"
            )
        if any(p in names for p in POSITION_FIELDS) and not all(
            p in names for p in POSITION_FIELDS
        ):
            raise ProfileError(
                f"profile {profile.name!r}: {POSITION_LEFT} and {POSITION_RIGHT} go together"
            )
        for rule in tm.unavailable_when:
            if not _PATH_RE.match(rule.path):
                raise ProfileError(f"profile {profile.name!r}: bad field path {rule.path!r}")
            if unknown := [s for s in rule.signals if s not in names]:
                raise ProfileError(
                    f"profile {profile.name!r}: unavailable_when names unmapped fields {unknown}"
                )
        for sig in tm.signals:
            key = f"{tm.group}.{sig}"
            if key in seen:
                raise ProfileError(
                    f"profile {profile.name!r}: {key} is mapped twice ({seen[key]}, {tm.topics[0]})"
                )
            seen[key] = tm.topics[0]


# ---------------------------------------------------------------------------------------------
# Built-in profiles


def imu_fields(with_orientation: bool) -> tuple[FieldMap, ...]:
    """sensor_msgs/Imu: specific force, angular rate and (optionally) orientation, all SI."""
    out = [
        FieldMap("accel_x_m_s2", "linear_acceleration.x"),
        FieldMap("accel_y_m_s2", "linear_acceleration.y"),
        FieldMap("accel_z_m_s2", "linear_acceleration.z"),
        FieldMap("gyro_x_rad_s", "angular_velocity.x"),
        FieldMap("gyro_y_rad_s", "angular_velocity.y"),
        FieldMap("gyro_z_rad_s", "angular_velocity.z"),
    ]
    if with_orientation:
        out += [
            FieldMap("quat_w", "orientation.w"),
            FieldMap("quat_x", "orientation.x"),
            FieldMap("quat_y", "orientation.y"),
            FieldMap("quat_z", "orientation.z"),
        ]
    return tuple(out)


NO_ORIENTATION = UnavailableRule(
    "orientation_covariance[0]", -1.0, ("quat_w", "quat_x", "quat_y", "quat_z")
)
"""REP-145: ``orientation_covariance[0] == -1`` means the IMU gives no orientation."""


def imu_topic(
    topics: Sequence[str], *, with_orientation: bool = True, required: bool = True, note: str = ""
) -> TopicMap:
    """A TopicMap for a sensor_msgs/Imu topic."""
    return TopicMap(
        Group.IMU,
        tuple(topics),
        IMU_TYPE,
        imu_fields(with_orientation),
        required=required,
        unavailable_when=(NO_ORIENTATION,) if with_orientation else (),
        note=note,
    )


def joint_state_topic(
    topic: str,
    left: str,
    right: str,
    *,
    with_effort: bool,
    required: bool = True,
    note: str = "",
    from_position: bool = False,
) -> TopicMap:
    """JointState wheel joints looked up by name: velocity (rad/s), or with ``from_position``
    the backward difference of position (rad), effort as current (A)."""
    if from_position:
        fields = [
            FieldMap(POSITION_LEFT, f"position[{left}]"),
            FieldMap(POSITION_RIGHT, f"position[{right}]"),
        ]
    else:
        fields = [
            FieldMap("speed_left_rad_s", f"velocity[{left}]"),
            FieldMap("speed_right_rad_s", f"velocity[{right}]"),
        ]
    if with_effort:
        fields += [
            FieldMap("current_left_a", f"effort[{left}]"),
            FieldMap("current_right_a", f"effort[{right}]"),
        ]
    return TopicMap(
        Group.WHEELS, (topic,), JOINT_STATE_TYPE, tuple(fields), required=required, note=note
    )


def twist_fields(msgtype: str, group: Group) -> tuple[FieldMap, ...]:
    """linear.x / angular.z of a Twist, TwistStamped (``twist.``) or Odometry (``twist.twist.``)."""
    prefix = {TWIST_TYPE: "", TWIST_STAMPED_TYPE: "twist.", ODOMETRY_TYPE: "twist.twist."}[msgtype]
    lin, ang = ("linear_m_s", "angular_rad_s") if group is Group.CMD else BODY_FIELDS
    return (FieldMap(lin, f"{prefix}linear.x"), FieldMap(ang, f"{prefix}angular.z"))


def default_profile() -> Profile:
    """The thesis mower layout: /imu/data (Imu), /wheels/state (JointState), /cmd_vel (Twist)."""
    return Profile(
        name="default",
        description="/imu/data Imu, /wheels/state JointState [left_wheel, right_wheel] "
        "(velocity rad/s, effort = motor current A), /cmd_vel Twist",
        topics=(
            imu_topic(["/imu/data"]),
            joint_state_topic("/wheels/state", "left_wheel", "right_wheel", with_effort=True),
            TopicMap(
                Group.CMD,
                ("/cmd_vel",),
                TWIST_TYPE,
                twist_fields(TWIST_TYPE, Group.CMD),
                required=False,
            ),
        ),
    )


def openmower_profile(
    motor_rev_per_wheel_rev: float = OPENMOWER_MOTOR_REV_PER_WHEEL_REV,
    right_sign: float = OPENMOWER_RIGHT_SIGN,
) -> Profile:
    """OpenMower low-level topics.

    * ``ll/imu/data_raw`` (sensor_msgs/Imu, no orientation) -> imu group.
    * ``ll/diff_drive/left_esc_status`` / ``right_esc_status`` (mower_msgs/ESCStatus) -> wheels:
      ``speed_*_rad_s = rpm * 2*pi/60 / motor_rev_per_wheel_rev`` (times ``right_sign`` on the
      right), ``current_*_a = current`` (A). One wheels row per pair of ESC messages (left and
      right of one cycle, received within 10 ms; a lone one's row holds the other side's latest
      value, NaN until both ESCs have been seen). ESCStatus has no header: t = log time.
    * ``cmd_vel`` or ``ll/cmd_vel`` (geometry_msgs/Twist, optional) -> cmd group.
    * ``ll/diff_drive/measured_twist`` (TwistStamped) is not mapped: it is OpenMower's estimate
      from the same ESC data, and the per-wheel rpm is the direct measurement.
    """
    if motor_rev_per_wheel_rev <= 0 or right_sign not in (-1.0, 1.0):
        raise ProfileError("openmower: motor_rev_per_wheel_rev must be > 0 and right_sign +-1")
    k = RPM_TO_RAD_S / motor_rev_per_wheel_rev
    return Profile(
        name="openmower",
        description="OpenMower ll/imu/data_raw Imu, ll/diff_drive/{left,right}_esc_status "
        "ESCStatus (rpm -> rad/s, current A), cmd_vel Twist",
        topics=(
            imu_topic(["ll/imu/data_raw"], with_orientation=False),
            TopicMap(
                Group.WHEELS,
                ("ll/diff_drive/left_esc_status",),
                ESC_STATUS_TYPE,
                (
                    FieldMap("speed_left_rad_s", "rpm", scale=k),
                    FieldMap("current_left_a", "current"),
                ),
            ),
            TopicMap(
                Group.WHEELS,
                ("ll/diff_drive/right_esc_status",),
                ESC_STATUS_TYPE,
                (
                    FieldMap("speed_right_rad_s", "rpm", scale=k * right_sign),
                    FieldMap("current_right_a", "current"),
                ),
            ),
            TopicMap(
                Group.CMD,
                ("cmd_vel", "ll/cmd_vel"),
                TWIST_TYPE,
                twist_fields(TWIST_TYPE, Group.CMD),
                required=False,
            ),
        ),
    )


BUILTINS: dict[str, Callable[[], Profile]] = {
    "default": default_profile,
    "openmower": openmower_profile,
}
"""Built-in profile factories by name (``auto`` is resolved against a log, see
:func:`auto_profile`)."""
AUTO = "auto"


# ---------------------------------------------------------------------------------------------
# TOML


def _as_tuple(value: Any, what: str) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ProfileError(f"{what} must be a string or a list of strings")


def profile_from_dict(doc: Mapping[str, Any], source: str) -> Profile:
    """Build a profile from a parsed TOML document (schema: docs/profiles.md)."""
    try:
        name = str(doc.get("name", Path(source).stem))
        entries = doc.get("topics")
        if not isinstance(entries, list) or not entries:
            raise ProfileError("needs at least one [[topics]] table")
        topics: list[TopicMap] = []
        for i, ent in enumerate(entries):
            where = f"[[topics]] #{i + 1}"
            unknown = set(ent) - {
                "group",
                "topic",
                "type",
                "required",
                "fields",
                "unavailable_when",
                "use_header_stamp",
                "note",
            }
            if unknown:
                raise ProfileError(f"{where}: unknown keys {sorted(unknown)}")
            try:
                group = Group(str(ent["group"]))
            except ValueError:
                raise ProfileError(
                    f"{where}: group must be one of {[g.value for g in Group]}"
                ) from None
            fields: list[FieldMap] = []
            for sig, spec in dict(ent["fields"]).items():
                if isinstance(spec, str):
                    fields.append(FieldMap(sig, spec))
                elif isinstance(spec, dict):
                    fields.append(
                        FieldMap(
                            sig,
                            str(spec["path"]),
                            float(spec.get("scale", 1.0)),
                            float(spec.get("offset", 0.0)),
                        )
                    )
                else:
                    raise ProfileError(f"{where}: field {sig} must be a path or a table")
            rules = tuple(
                UnavailableRule(
                    str(r["path"]),
                    float(r["equals"]),
                    _as_tuple(r["fields"], f"{where} unavailable_when.fields"),
                )
                for r in ent.get("unavailable_when", [])
            )
            topics.append(
                TopicMap(
                    group=group,
                    topics=_as_tuple(ent["topic"], f"{where} topic"),
                    msgtype=normalize_msgtype(str(ent["type"])),
                    fields=tuple(fields),
                    required=bool(ent.get("required", True)),
                    unavailable_when=rules,
                    use_header_stamp=bool(ent.get("use_header_stamp", True)),
                    note=str(ent.get("note", "")),
                )
            )
        return Profile(
            name=name,
            description=str(doc.get("description", "")),
            topics=tuple(topics),
            wheel_radius_m=float(doc.get("wheel_radius_m", WHEEL_RADIUS_M)),
            track_width_m=float(doc.get("track_width_m", TRACK_WIDTH_M)),
            source=source,
        )
    except ProfileError as err:
        raise ProfileError(f"profile file {source}: {err}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise ProfileError(f"profile file {source}: missing or bad value {err}") from None


def load_profile_file(path: Path) -> Profile:
    """Read a TOML profile file; ProfileError (one line) when unreadable or malformed."""
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as err:
        raise ProfileError(f"cannot read profile file {path}: {err.strerror}") from err
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(f"profile file {path} is not valid TOML: {err}") from err
    return profile_from_dict(doc, str(path))


def get_profile(name_or_path: str | Path | None) -> Profile | None:
    """A built-in profile by name, a TOML file by path, or None for ``auto``/None (the caller
    then matches the built-ins and falls back to :func:`auto_profile`)."""
    if name_or_path is None:
        return None
    if isinstance(name_or_path, Path) or name_or_path.endswith(".toml") or "/" in name_or_path:
        path = Path(name_or_path)
        if not path.exists():
            raise ProfileError(f"profile file {path} does not exist")
        return load_profile_file(path)
    if name_or_path == AUTO:
        return None
    if name_or_path in BUILTINS:
        return BUILTINS[name_or_path]()
    raise ProfileError(
        f"unknown profile {name_or_path!r}; built-in profiles: "
        f"{', '.join([*BUILTINS, AUTO])} (or a path to a .toml profile file)"
    )


# ---------------------------------------------------------------------------------------------
# Matching a profile against a log


def _describe_topics(log_topics: Mapping[str, str]) -> str:
    return ", ".join(f"{t} ({ty})" for t, ty in sorted(log_topics.items())) or "none"


def resolve(profile: Profile, log_topics: Mapping[str, str]) -> ProfileMatch:
    """Bind each TopicMap to a topic of the log (``{topic: msgtype}``).

    Raises ProfileError (one line naming the log's topics) when a required topic is absent or
    has the wrong type.
    """
    by_norm = {normalize_topic(t): t for t in log_topics}
    out = ProfileMatch(profile)
    problems: list[str] = []
    for tm in profile.topics:
        found = next(
            (by_norm[normalize_topic(t)] for t in tm.topics if normalize_topic(t) in by_norm), None
        )
        if found is None:
            if tm.required:
                problems.append(f"{' or '.join(tm.topics)} ({tm.msgtype}) missing")
            else:
                out.missing_optional.append(tm)
            continue
        have = normalize_msgtype(log_topics[found])
        if have != tm.msgtype:
            if tm.required:
                problems.append(f"{found} is {have}, expected {tm.msgtype}")
            else:
                out.missing_optional.append(tm)
            continue
        out.resolved.append(ResolvedTopic(tm, found, have))
    if problems:
        raise ProfileError(
            f"profile {profile.name!r} does not fit this log: {'; '.join(problems)}. "
            f"The log has: {_describe_topics(log_topics)}"
        )
    return out


def auto_profile(
    log_topics: Mapping[str, str],
    counts: Mapping[str, int] | None = None,
    joint_names: Mapping[str, Sequence[str]] | None = None,
    joint_lengths: Mapping[str, Mapping[str, int]] | None = None,
) -> Profile:
    """Detect a mapping from message types and from what the first messages carry.

    * imu: the sensor_msgs/Imu topic with most messages (orientation used unless
      ``orientation_covariance[0] == -1``).
    * wheels: a sensor_msgs/JointState with exactly one joint containing "left" and one
      containing "right" whose first message fills ``velocity`` for every joint (velocity
      only: in ROS ``effort`` is usually torque, so currents stay unavailable), else fills
      ``position`` (speeds are backward differences of the positions); else nav_msgs/Odometry,
      else a Twist/TwistStamped whose name does not contain "cmd": wheel speeds derived from
      body speed and yaw rate (currents unavailable).
    * cmd: a Twist/TwistStamped whose name contains "cmd".

    ``counts``: messages per topic (to choose among candidates); ``joint_names``: the ``name``
    list of the first message of each JointState topic; ``joint_lengths``: the lengths of
    its ``velocity`` and ``position`` arrays (unknown: velocity is assumed).
    Raises ProfileError naming the log's topics when neither IMU nor wheel motion is found.
    """
    n = counts or {}
    types = {t: normalize_msgtype(ty) for t, ty in log_topics.items()}

    def best(cands: list[str]) -> str | None:
        return max(cands, key=lambda t: (n.get(t, 0), -len(t))) if cands else None

    entries: list[TopicMap] = []
    imu = best([t for t, ty in types.items() if ty == IMU_TYPE])
    if imu:
        entries.append(imu_topic([imu], note="auto: sensor_msgs/Imu"))
    wheels: TopicMap | None = None
    for t, ty in sorted(types.items()):
        names = (joint_names or {}).get(t, ())
        if ty != JOINT_STATE_TYPE or not (joints := wheel_joints(names)):
            continue
        lengths = (joint_lengths or {}).get(t)
        if lengths is None or lengths.get("velocity", 0) == len(names):
            wheels = joint_state_topic(
                t,
                *joints,
                with_effort=False,
                note="auto: JointState velocity; effort not assumed current",
            )
        elif lengths.get("position", 0) == len(names):
            wheels = joint_state_topic(
                t,
                *joints,
                with_effort=False,
                from_position=True,
                note="auto: JointState has no velocity: wheel speeds from position "
                "differences; effort not assumed current",
            )
        else:
            continue
        break
    twists = [t for t, ty in types.items() if ty in (TWIST_TYPE, TWIST_STAMPED_TYPE)]
    cmd = best([t for t in twists if "cmd" in t.lower()])
    if wheels is None:
        odom = best([t for t, ty in types.items() if ty == ODOMETRY_TYPE])
        motion = odom or best([t for t in twists if "cmd" not in t.lower()])
        if motion:
            wheels = TopicMap(
                Group.WHEELS,
                (motion,),
                types[motion],
                twist_fields(types[motion], Group.WHEELS),
                note=f"auto: wheel speeds derived from {types[motion].split('/')[-1]} body "
                "speed and yaw rate; currents unavailable",
            )
    if wheels:
        entries.append(wheels)
    if cmd:
        entries.append(
            TopicMap(
                Group.CMD,
                (cmd,),
                types[cmd],
                twist_fields(types[cmd], Group.CMD),
                note="auto: command twist",
            )
        )
    if imu is None and wheels is None:
        raise ProfileError(
            "auto-detection found no sensor_msgs/Imu, JointState, Odometry or Twist topic. "
            f"The log has: {_describe_topics(log_topics)}"
        )
    return Profile(
        name=AUTO, description="detected from message types", topics=tuple(entries), source="auto"
    )


def wheel_joints(names: Sequence[str]) -> tuple[str, str] | None:
    """(left, right) joint names when exactly one name contains "left" and one "right"."""
    left = [x for x in names if "left" in x.lower()]
    right = [x for x in names if "right" in x.lower()]
    return (left[0], right[0]) if len(left) == 1 and len(right) == 1 else None


def builtin_match(log_topics: Mapping[str, str]) -> Profile | None:
    """The first built-in profile whose required topics the log has, else None."""
    for factory in BUILTINS.values():
        prof = factory()
        try:
            resolve(prof, log_topics)
        except ProfileError:
            continue
        return prof
    return None
