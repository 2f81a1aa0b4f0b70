"""``alarm.png`` of a clip: the signals and statistics around the moment, for bug trackers
that show images but not ``.rrd`` files.

Drawn with matplotlib's headless Agg backend (optional extra ``mowerwatch[clip]``): it needs
no display, no GPU and no viewer, runs in a second, and gives the same picture every run.
Rows, all on one time axis in seconds from the moment: alarm lanes (combined, each
detector, ground truth), each alarming detector's statistics divided by their thresholds
(alarm above 1), then the inputs (specific force, angular rate, wheel speeds, motor
currents, drive command).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mowerwatch.signals import FAULT_CODES, GROUP_FIELDS, Group
from mowerwatch.truth import TruthEvent

if TYPE_CHECKING:
    from mowerwatch.apps.clip import Moment
    from mowerwatch.engine.replay import ReplayResult
    from mowerwatch.sinks.memory import MemorySink

_NS = 1_000_000_000

_INPUTS: tuple[tuple[Group, tuple[str, ...], str], ...] = (
    (Group.IMU, ("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2"), "specific force, m/s²"),
    (Group.IMU, ("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s"), "angular rate, rad/s"),
    (Group.WHEELS, ("speed_left_rad_s", "speed_right_rad_s"), "wheel speed, rad/s"),
    (Group.WHEELS, ("current_left_a", "current_right_a"), "motor current, A"),
    (Group.CMD, ("linear_m_s", "angular_rad_s"), "command, m/s | rad/s"),
)
MAX_STAT_ROWS = 3
"""At most this many detectors get a statistics row (those alarming in the window first)."""


def draw_alarm_png(
    path: Path,
    mem: MemorySink,
    result: ReplayResult,
    moment: Moment,
    window_ns: tuple[int, int],
    truth: Sequence[TruthEvent],
    source_name: str = "",
) -> None:
    """Write the picture of ``window_ns`` (log clock) around ``moment`` to ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    t_ref = moment.t_ns
    w0, w1 = window_ns

    def rel(t: np.ndarray) -> np.ndarray:
        return np.asarray((t - t_ref) / _NS, dtype=np.float64)

    def in_win(t: np.ndarray) -> np.ndarray:
        return np.asarray((t >= w0) & (t <= w1))

    alarming = [
        n
        for n, alarms in result.detector_alarms.items()
        if any(a.end_ns >= w0 and a.start_ns <= w1 for a in alarms)
    ]
    stat_rows = ([moment.detector] if moment.detector else []) + alarming
    stat_rows = list(dict.fromkeys(n for n in stat_rows if n))[:MAX_STAT_ROWS]
    inputs = [
        (g, [f for f in fields if f in mem.groups.get(g, ())], label)
        for g, fields, label in _INPUTS
    ]
    inputs = [(g, f, label) for g, f, label in inputs if f and mem.rows(g)]
    n_rows = 1 + len(stat_rows) + len(inputs)
    fig, axes = plt.subplots(
        n_rows,
        1,
        sharex=True,
        figsize=(10, 1.0 + 1.6 * n_rows),
        gridspec_kw={"height_ratios": [1.4] + [1.0] * (n_rows - 1)},
    )
    axes_list: list[Any] = list(np.atleast_1d(axes))
    cmap = plt.get_cmap("tab10")
    colors = {c: cmap(i % 10) for i, c in enumerate(FAULT_CODES)}

    lanes: list[tuple[str, list[tuple[int, int, str]]]] = [
        ("combined", [(a.start_ns, a.end_ns, a.fault) for a in result.alarms])
    ]
    lanes += [
        (n, [(a.start_ns, a.end_ns, a.fault) for a in result.detector_alarms.get(n, [])])
        for n in result.detectors
    ]
    if truth:
        lanes.append(("truth", [(e.start_ns, e.end_ns, e.kind) for e in truth]))
    ax = axes_list[0]
    seen: set[str] = set()
    for row, (_name, spans) in enumerate(lanes):
        for s_ns, e_ns, fault in spans:
            if e_ns < w0 or s_ns > w1:
                continue
            x0, x1 = rel(np.array([max(s_ns, w0), min(e_ns, w1)]))
            ax.barh(
                row,
                max(x1 - x0, 0.02),
                left=x0,
                height=0.7,
                color=colors.get(fault, "grey"),
                label=fault if fault not in seen else None,
            )
            seen.add(fault)
    ax.set_yticks(range(len(lanes)), [n for n, _ in lanes], fontsize=7)
    ax.set_ylim(len(lanes) - 0.5, -0.5)
    ax.set_title(f"{source_name or result.source_name}: {moment.title}", fontsize=10)
    if seen:
        ax.legend(fontsize=7, loc="upper left", ncol=4)

    for ax, name in zip(axes_list[1 : 1 + len(stat_rows)], stat_rows, strict=True):
        out = mem.output(name)
        keep = in_win(out.t_ns)
        x = rel(out.t_ns[keep])
        for s, v in out.statistics.items():
            th = out.thresholds.get(s)
            if th is None:
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = v[keep] / th[keep]
            ax.plot(x, ratio, lw=0.9, label=s)
        ax.axhline(1.0, color="red", lw=0.8, ls="--")
        ax.set_ylabel(f"{name}\nstat / thr", fontsize=7)
        ax.legend(fontsize=6, loc="upper left", ncol=3)

    for ax, (g, fields, label) in zip(axes_list[1 + len(stat_rows) :], inputs, strict=True):
        chunks = mem.inputs.get(g, [])
        t = np.concatenate([c.t_ns for c in chunks])
        v = np.concatenate([c.values for c in chunks])
        keep = in_win(t)
        for f in fields:
            ax.plot(rel(t[keep]), v[keep, GROUP_FIELDS[g].index(f)], lw=0.7, label=f)
        ax.set_ylabel(label, fontsize=7)
        ax.legend(fontsize=6, loc="upper left", ncol=3)

    for ax in axes_list:
        ax.axvline(0.0, color="black", lw=0.8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
    axes_list[-1].set_xlim(float(rel(np.array([w0]))[0]), float(rel(np.array([w1]))[0]))
    axes_list[-1].set_xlabel("time from the moment, s", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90, metadata={"Software": None})
    plt.close(fig)
