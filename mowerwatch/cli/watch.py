"""``mowerwatch watch``: the detectors on a running robot, through a Foxglove bridge."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer

from mowerwatch.cli import fail, guarded, options


def register(app: typer.Typer) -> None:
    """Add the ``watch`` command."""

    @app.command(
        "watch",
        help=(
            "Run every detector live on a robot's Foxglove WebSocket bridge; print alarms as "
            "they start and end.\n\n"
            "URL is the bridge, e.g. ws://robot:8765 (foxglove_bridge, ROS 1 or ROS 2). "
            "Stop with Ctrl-C (or --duration): the recording, raw log and report are closed "
            "cleanly.\n\n"
            "Examples:\n\n"
            "  mowerwatch watch ws://robot:8765 --spawn --record live.mcap --report live.json\n\n"
            "  mowerwatch watch ws://robot:8765 --profile openmower --config mower.toml "
            "--record live.bag\n\n"
            "  mowerwatch replay live.mcap --report replayed.json   # same alarms, later"
        ),
    )
    @guarded
    def watch_cmd(
        url: str = typer.Argument(..., help="Foxglove WebSocket URL, ws://HOST:PORT."),
        profile: str | None = options.profile_option(),
        config: Path | None = options.config_option(),
        detector: list[str] = options.detector_option(),
        spawn: bool = options.spawn_option(),
        connect: str | None = options.connect_option(),
        save: Path | None = options.save_option(),
        report: Path | None = options.report_option(),
        record: Path | None = typer.Option(
            None,
            "--record",
            help="Write what arrived to this .mcap (ROS 2 bridge) or .bag (ROS 1 bridge).",
        ),
        duration: float | None = typer.Option(
            None, "--duration", help="Stop after this many seconds (default: until Ctrl-C)."
        ),
        stall: float = typer.Option(
            1.0, "--stall", help="Report a topic as stalled after this many silent seconds."
        ),
        wait: float = typer.Option(
            5.0,
            "--wait",
            help="While the profile's topics are not advertised yet, wait this many seconds.",
        ),
    ) -> None:
        from mowerwatch.apps.watch import live_report, watch
        from mowerwatch.engine.setup import (
            make_detectors,
            rate_summary,
            recording_id,
            recording_properties,
        )
        from mowerwatch.outputs import check_outputs
        from mowerwatch.sinks.raw_recorder import RECORD_SUFFIXES
        from mowerwatch.sinks.report import build_report, write_report
        from mowerwatch.sources.foxglove import config_imu_rate_hz, open_foxglove
        from mowerwatch.sources.mounting import apply_config_mount
        from mowerwatch.stopping import current_stop

        # SIGINT/SIGTERM: the source stops reading, the engine finishes what arrived, and the
        # recording, raw log and report are written (the usual way to end a watch: exit 0)
        stop = current_stop().defer()
        if save is not None and save.suffix != ".rrd":
            raise fail(f"--save expects a .rrd file name, got {save}")
        if record is not None and record.suffix not in RECORD_SUFFIXES:
            raise fail(f"--record expects a .mcap or .bag file name, got {record}")
        if duration is not None and duration <= 0:
            raise fail(f"--duration must be > 0, got {duration}")
        if stall <= 0:
            raise fail(f"--stall must be > 0, got {stall}")
        check_outputs(
            [config] if config is not None else [],
            {"--save": save, "--report": report, "--record": record},
        )
        cfg: dict[str, Any] | None = None
        if config is not None:
            from mowerwatch.config import load_config

            cfg = load_config(config)
        if wait < 0:
            raise fail(f"--wait must be >= 0, got {wait}")
        source = open_foxglove(
            url, profile, stall_s=stall, wait_s=wait, imu_rate_hz=config_imu_rate_hz(cfg)
        )
        try:
            # the IMU rows turned by the config's [imu_mount], as replay --config turns them
            apply_config_mount(source, cfg)
            typer.echo(
                f"watching {url} ({source.profile_name} profile): " + ", ".join(source.subscribed)
            )
            for topic, why in sorted(source.unreadable.items()):
                typer.echo(f"warning: {topic} left out: {why}", err=True)
            orientation = source.orientation_source
            if orientation.startswith("estimated"):
                typer.echo(f"imu orientation {orientation}")
            # a live feed cannot measure its rates up front: the config's, else the
            # calibration's fitted rates, else the reference mower's (said below)
            detectors, skipped = make_detectors(source.available, cfg, detector or None)
            for name, why in skipped.items():
                typer.echo(f"skipped detector {name}: {why}", err=True)
            for line in rate_summary(detectors):
                typer.echo(line)
            if any(r.source == "default" for d in detectors for r in d.rates.values()):
                typer.echo(
                    "sample rates: the simulated reference mower's (imu 180 Hz, wheels 18 Hz) "
                    "where neither the config nor its calibration gives one; a live feed is "
                    "not measured (set imu_rate_hz / wheel_rate_hz, or calibrate)"
                )
            props = recording_properties(
                input_name=url,
                sha256=None,
                profile=source.profile_name,
                detectors=detectors,
                skipped=skipped,
                config_path=config,
            )
            props["live_started_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            if orientation:
                props["imu.orientation"] = orientation
            sink = options.open_rerun_sink(
                url, save=save, spawn=spawn, connect=connect, recording_id=recording_id(props)
            )
            source.until = lambda: stop() is not None
            try:
                run = watch(
                    source,
                    detectors,
                    sink,
                    properties=props,
                    skipped=skipped,
                    record=record,
                    duration_s=duration,
                    print_line=lambda line: typer.echo(line),
                )
            except BaseException:
                if sink is not None:
                    sink.abort()  # an existing recording at --save stays as it was
                raise
        finally:
            source.client.close()
        from mowerwatch.cli.replay import summarize

        if stop() is not None:
            run.stopped_by = str(stop())
            run.result.interrupted = stop()

        saved = []
        if save is not None:
            saved.append(f"recording saved to {save}")
        if record is not None:
            saved.append(f"{run.recorded_messages} messages recorded to {record}")
        if report is not None:
            doc = build_report(run.result, input_path=None, sha256=None, recording=save)
            doc["input"]["orientation"] = orientation or None  # as replay's report
            doc["live"] = live_report(run)
            write_report(report, doc)
            saved.append(f"report written to {report}")
        lat = live_report(run)["alarm_latency_s"]
        if lat["n"]:
            saved.append(
                f"alarm latency: median {lat['median']:.3f} s, p99 {lat['p99']:.3f} s "
                f"({lat['n']} alarm(s))"
            )
        if source.outages:
            saved.append(
                f"connection lost {len(source.outages)} time(s), "
                f"{sum(o.duration_s or 0 for o in source.outages):.1f} s in total"
            )
        lines = summarize(run.result, saved)
        lines[0] = lines[0].replace("replayed", "watched", 1)
        for line in lines:
            typer.echo(line)
