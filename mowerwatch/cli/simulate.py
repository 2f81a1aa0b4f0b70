"""``mowerwatch simulate``: write simulated logs with labelled external forces."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from mowerwatch.cli import guarded
from mowerwatch.errors import SimulationError

HELP = """Simulate the thesis mower and write a ROS1 .bag or ROS2 .mcap log, with ground truth.

Every log gets a sidecar <log>.truth.json and a /mowerwatch/truth topic. The same scenario
and seed give a byte-identical log; the random streams are keyed by (seed, scenario), so two
scenarios run with the same seed share no noise.

Examples:

\b
  mowerwatch simulate --list
  mowerwatch simulate lift_front_driving --duration 30 --seed 1 --out lift.bag
  mowerwatch simulate fault_free_mixed --duration 3600 --out hour.mcap --mass 12.5
  mowerwatch simulate collision_standing --duration 40 --out c.bag --terrain rough
  mowerwatch simulate lift_side_driving --imu-rate 30 --wheel-rate 10 --out husky_rates.bag
  mowerwatch simulate --suite quick --out suite/
  mowerwatch simulate mowing_lift_front --duration 150 --out v.bag --mower variant.toml
  mowerwatch simulate fault_free_mowing --out v.bag --param imu_offset_x_m=0.10
  mowerwatch simulate mowing_lift_back --duration 150 --out om.bag --layout openmower
  mowerwatch simulate --suite mowing --layout raw-imu --out suite_raw/

--layout writes the same run with other topics: default (Imu with orientation, JointState),
raw-imu (the Imu without orientation: the attitude is estimated when read) or openmower
(ll/imu/data_raw without orientation, two mower_msgs/ESCStatus with int16 rpm and current;
read it with --profile openmower). The truth is the same in every layout.

A mower variant file is a TOML table [sim] of simulator parameters (MowerParams fields, see
docs/simulator.md), e.g. mass_kg = 14.3, torque_constant_nm_a = 5.6, imu_offset_x_m = 0.10,
wheel_ticks_per_rev = 512. --param NAME=VALUE (repeatable) overrides single fields after the
file; --mass, --noise-scale and --terrain-scale override both.
"""


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command to the CLI."""
    app.command("simulate", help=HELP, no_args_is_help=True)(simulate_cmd)


@guarded
def simulate_cmd(
    scenario: str = typer.Argument(
        None, help="Scenario name (see --list), e.g. lift_front_driving.", show_default=False
    ),
    duration: float = typer.Option(30.0, "--duration", "-d", help="Simulated seconds."),
    seed: int = typer.Option(0, "--seed", "-s", help="Random seed (same seed, same log)."),
    out: Path = typer.Option(
        None,
        "--out",
        "-o",
        help="Output file (.bag/.mcap), or folder with --suite.",
        show_default=False,
    ),
    fmt: str = typer.Option(
        None,
        "--format",
        "-f",
        help="bag (ROS1) or mcap (ROS2); default from the suffix.",
        show_default=False,
    ),
    mass: float = typer.Option(
        None, "--mass", help="Mower mass, kg (7.7-14.3; default 11).", show_default=False
    ),
    mower: Path = typer.Option(
        None,
        "--mower",
        help="Mower variant: a TOML file with a [sim] table of simulator parameters.",
        show_default=False,
    ),
    param: list[str] = typer.Option(
        None,
        "--param",
        "-p",
        help="Simulator parameter NAME=VALUE (repeatable), e.g. imu_offset_x_m=0.1.",
        show_default=False,
    ),
    terrain: str = typer.Option(
        None,
        "--terrain",
        help="Lawn preset: flat, gentle, slopes, rough, mixed (default: the scenario's).",
        show_default=False,
    ),
    noise_scale: float = typer.Option(
        None,
        "--noise-scale",
        help="Multiply all sensor noise, bias and vibration (0 = ideal; default 1).",
        show_default=False,
    ),
    terrain_scale: float = typer.Option(
        None,
        "--terrain-scale",
        help="Multiply bump heights and grass-load fluctuation (default 1).",
        show_default=False,
    ),
    imu_rate: float = typer.Option(
        None,
        "--imu-rate",
        help="IMU sample rate, Hz (default 180; a whole multiple of --wheel-rate).",
        show_default=False,
    ),
    wheel_rate: float = typer.Option(
        None,
        "--wheel-rate",
        help="Wheel sample and speed-loop rate, Hz (default 18).",
        show_default=False,
    ),
    suite: str = typer.Option(
        None,
        "--suite",
        help="Write a whole suite (smoke, quick, mowing, mowing_tune, mowing_replicate, "
        "mowing_replicate2, thesis) into --out.",
        show_default=False,
    ),
    compress: str = typer.Option(
        None,
        "--compress",
        help="Chunk compression for .bag output: lz4 or bz2 (suites: lz4 by default).",
        show_default=False,
    ),
    layout: str = typer.Option(
        "default",
        "--layout",
        help="Topics: default, raw-imu (no IMU orientation) or openmower (raw IMU + ESCStatus).",
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite existing outputs."),
    list_: bool = typer.Option(False, "--list", help="List scenarios, terrains and suites."),
) -> None:
    """Simulate the thesis mower and write a log with ground truth."""
    from mowerwatch.sim.core import LOG_EPOCH_NS, physics_steps
    from mowerwatch.sim.layouts import LAYOUT_SPECS, get_layout
    from mowerwatch.sim.params import MowerParams, load_variant, parse_param_assignments
    from mowerwatch.sim.scenarios import REGISTRY
    from mowerwatch.sim.suites import SUITES, write_suite
    from mowerwatch.sim.terrain import TERRAINS
    from mowerwatch.sim.writer import write_log

    if list_:
        typer.echo("Scenarios:")
        for name in sorted(REGISTRY):
            typer.echo(f"  {name:24s} {REGISTRY[name].description}")
        typer.echo("Terrains: " + ", ".join(TERRAINS))
        typer.echo("Layouts:")
        for name, spec in LAYOUT_SPECS.items():
            typer.echo(f"  {name:10s} {spec.description} (read with --profile {spec.profile})")
        typer.echo("Suites:")
        for name, (desc, entries) in SUITES.items():
            typer.echo(f"  {name:8s} {len(entries):3d} logs  {desc}")
        return
    overrides: dict[str, object] = {"noise_scale": 1.0, "terrain_scale": 1.0}
    if mower is not None:
        overrides.update(load_variant(mower))
    overrides.update(parse_param_assignments(param or []))
    for name, value in (
        ("mass_kg", mass),
        ("noise_scale", noise_scale),
        ("terrain_scale", terrain_scale),
        ("imu_rate_hz", imu_rate),
        ("control_rate_hz", wheel_rate),
    ):
        if value is not None:
            overrides[name] = value
    params = MowerParams().with_overrides(**overrides)  # bad values fail before any write
    physics_steps(params.imu_rate_hz, params.control_rate_hz)  # rates the simulator can run
    get_layout(layout)
    if suite is not None:
        if out is None:
            raise SimulationError("--suite needs --out DIR")
        t0 = time.monotonic()

        def progress(i: int, n: int, summary: object) -> None:
            typer.echo(f"[{i}/{n}] {getattr(summary, 'path', '')}", err=True)

        suite_path = write_suite(
            suite,
            out,
            fmt=fmt or "bag",
            overwrite=force,
            compression=compress or "lz4",
            progress=progress,
            layout=layout,
            **overrides,
        )
        typer.echo(f"wrote {suite_path} in {time.monotonic() - t0:.1f} s")
        return
    if scenario is None:
        raise SimulationError("give a SCENARIO (see --list) or --suite NAME")
    if out is None:
        raise SimulationError("--out FILE is required (e.g. --out run.bag)")
    t0 = time.monotonic()
    summary = write_log(
        out,
        scenario,
        duration,
        seed,
        fmt=fmt,
        terrain=terrain,
        overwrite=force,
        compression=compress,
        layout=layout,
        **overrides,
    )
    wall = time.monotonic() - t0
    n_msgs = sum(summary.messages.values())
    typer.echo(
        f"wrote {summary.path} ({summary.fmt}, {layout} layout, {duration:g} s, {n_msgs} messages, "
        f"{len(summary.truth)} events) in {wall:.1f} s"
    )
    for ev in summary.truth:
        typer.echo(
            f"  {ev.kind:11s} {ev.mode:8s} {ev.side or '-':5s} size {ev.size:g} {ev.size_unit:5s}"
            f" t = {(ev.start_ns - LOG_EPOCH_NS) / 1e9:.2f}"
            f"-{(ev.end_ns - LOG_EPOCH_NS) / 1e9:.2f} s"
        )
