"""Calibration from fault-free logs: every calibratable detector, errors, the CLI."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mowerwatch.calibration import calibrate, calibrate_logs
from mowerwatch.cli import _register_all, app
from mowerwatch.config import load_config
from mowerwatch.errors import CalibrationError
from tests.detectors.synth import make_log
from tests.sources.bagutil import holed_copy


@pytest.mark.slow
def test_calibrate_logs_fits_every_registered_detector() -> None:
    from mowerwatch.detectors import REGISTRY

    logs = [make_log(60.0, seed=s, drive=((5.0, 50.0),))[0] for s in (1, 2)]
    tables = calibrate_logs(logs, mass_kg=11.0, strict=False)
    expected = set(REGISTRY)  # fit is a required member of every detector
    assert {"pitch_current_static", "standstill"} <= set(tables) <= expected
    assert tables["pitch_current_static"]["mass_source"] == "given"


def test_a_log_without_driving_names_the_detector_the_log_and_what_is_missing() -> None:
    standing_only = make_log(30.0, seed=1, drive=())[0]
    with pytest.raises(CalibrationError) as err:
        calibrate_logs([standing_only], names=["yard.bag"], detectors=["pitch_current_static"])
    msg = str(err.value)
    assert "pitch_current_static" in msg and "yard.bag" in msg
    assert "no driving-straight segment of >= 5 s" in msg


def test_partial_calibration_leaves_out_what_cannot_be_fitted() -> None:
    standing_only = make_log(30.0, seed=1, drive=())[0]
    tables = calibrate_logs(
        [standing_only], detectors=["pitch_current_static", "standstill"], strict=False
    )
    assert set(tables) == {"standstill"}


def test_calibrate_rejects_no_logs_and_a_bad_mass() -> None:
    with pytest.raises(CalibrationError, match="no log"):
        calibrate_logs([])
    with pytest.raises(CalibrationError, match="mass"):
        calibrate_logs([make_log(10.0)[0]], mass_kg=-1.0)


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mowerwatch.sim.writer import write_log

    path = tmp_path_factory.mktemp("cal") / "lawn.bag"
    write_log(path, "fault_free_turns", 60.0, 3)  # straight legs and a 30 s stop
    return path


def test_calibrate_reads_a_log_file_and_records_its_sha256(sim_bag: Path) -> None:
    from mowerwatch.engine.replay import file_sha256

    doc = calibrate([sim_bag], detectors=["pitch_current_static", "standstill"])
    assert doc["meta"]["inputs"] == [str(sim_bag)]
    assert doc["meta"]["input_sha256"] == [file_sha256(sim_bag)]
    pc = doc["pitch_current_static"]
    assert abs(pc["a"] - 0.0131) < 4 * pc["a_stderr"]


def test_cli_calibrate_writes_a_toml_that_replay_can_load(sim_bag: Path, tmp_path: Path) -> None:
    _register_all()
    out = tmp_path / "mower.toml"
    result = CliRunner().invoke(app, ["calibrate", str(sim_bag), "--out", str(out), "--partial"])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output
    doc = load_config(out)
    assert tomllib.loads(out.read_text()) == doc
    assert doc["meta"]["tool"] == "mowerwatch"
    assert doc["pitch_current_static"]["a_unit"] == "A/N"
    assert doc["standstill"]["gyro_x_sigma"] > 0


def test_cli_calibrate_fits_what_a_standing_only_log_carries(tmp_path: Path) -> None:
    from mowerwatch.sim.writer import write_log

    path = tmp_path / "parked.bag"
    write_log(path, "fault_free_standing", 20.0, 1)
    _register_all()
    out = tmp_path / "m.toml"
    result = CliRunner().invoke(app, ["calibrate", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    doc = load_config(out)
    assert "standstill" in doc and "pitch_current_static" not in doc
    lines = [ln for ln in result.output.splitlines() if "not calibrated: " in ln]
    assert any("pitch_current_static" in ln and "driving" in ln for ln in lines)
    assert doc["meta"]["not_calibrated"] == [ln.split("not calibrated: ", 1)[1] for ln in lines]
    strict = CliRunner().invoke(
        app, ["calibrate", str(path), "--out", str(tmp_path / "s.toml"), "--strict"]
    )
    assert strict.exit_code == 2
    err = [ln for ln in strict.output.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("ERROR: cannot calibrate")
    assert "parked.bag" in err[0] and not (tmp_path / "s.toml").exists()


def test_calibration_fails_only_when_nothing_can_be_fitted() -> None:
    import numpy as np

    from mowerwatch.signals import Group, GroupChunk

    log = dict(make_log(30.0, seed=1, drive=())[0])
    log[Group.IMU] = GroupChunk(
        Group.IMU, log[Group.IMU].t_ns, np.full_like(log[Group.IMU].values, np.nan)
    )
    reasons: dict[str, str] = {}
    with pytest.raises(CalibrationError, match="cannot calibrate any detector"):
        calibrate_logs([log], names=["no_imu.bag"], strict=False, not_fitted=reasons)
    assert reasons["standstill"].startswith("missing input imu.")


def test_cli_calibrate_reports_a_missing_file(tmp_path: Path) -> None:
    _register_all()
    result = CliRunner().invoke(app, ["calibrate", str(tmp_path / "none.bag")])
    assert result.exit_code == 2 and "ERROR:" in result.output


def test_cli_calibrate_fits_with_and_writes_the_settings_given(
    sim_bag: Path, tmp_path: Path
) -> None:
    from mowerwatch.config import split_detector_table

    _register_all()
    out = tmp_path / "mower.toml"
    args = ["calibrate", str(sim_bag), "--out", str(out)]
    gate = "odometry_kf.climb_gate_current_factor=1"
    result = CliRunner().invoke(
        app, [*args, "--set", gate, "--set", "standstill.threshold_scale=2"]
    )
    assert result.exit_code == 0, result.output
    doc = load_config(out)
    _, kf = split_detector_table(doc["odometry_kf"], "odometry_kf")
    _, still = split_detector_table(doc["standstill"], "standstill")
    assert kf == {"climb_gate_current_factor": 1} and still == {"threshold_scale": 2}
    assert "odometry_kf.climb_gate_current_factor = 1: fitted with it" in result.output
    assert "standstill.threshold_scale = 2: written to its table" in result.output
    assert "odometry_kf climb gate: no test while a wheel draws >= " in result.output
    for bad in ("odometry_kf.no_such_key=1", "odometry_kf", "odometry_kf.tail_margin=-1"):
        failed = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "x.toml"), "--set", bad])
        lines = [ln for ln in failed.output.splitlines() if ln.strip()]
        assert failed.exit_code == 2 and len(lines) == 1 and lines[0].startswith("ERROR:")
        assert not (tmp_path / "x.toml").exists()


def test_calibrate_logs_passes_settings_to_the_fits_that_take_them() -> None:
    from mowerwatch.calibration import fit_takes_settings

    assert fit_takes_settings("odometry_kf") and not fit_takes_settings("standstill")
    logs = [make_log(40.0, seed=2, drive=((5.0, 35.0),))[0]]
    on = {"odometry_kf": {"climb_gate_current_factor": 1.0}}
    tables = calibrate_logs(logs, detectors=["odometry_kf"], settings=on)
    assert tables["odometry_kf"]["climb_gate_current_factor"] == 1.0
    assert (
        "climb_gate_current_factor"
        not in calibrate_logs(logs, detectors=["odometry_kf"])["odometry_kf"]
    )


def test_a_log_is_fitted_in_pieces_between_its_data_gaps() -> None:
    from mowerwatch.calibration import split_at_gaps
    from mowerwatch.engine.replay import collect
    from mowerwatch.signals import Group, GroupChunk
    from mowerwatch.sim.source import SimSource

    full = collect(SimSource("fault_free_mowing", 60.0, 4, terrain="rough"))
    t0 = min(int(c.t_ns[0]) for c in full.values() if len(c))

    def holed(holes: dict[Group, list[tuple[float, float]]]) -> dict[Group, GroupChunk]:
        out = {}
        for group, chunk in full.items():
            rel = (chunk.t_ns - t0) * 1e-9
            keep = np.ones(rel.shape[0], dtype=bool)
            for a, b in holes.get(group, []):
                keep &= (rel < a) | (rel >= b)
            out[group] = GroupChunk(group, chunk.t_ns[keep], chunk.values[keep])
        return out

    log = holed({Group.IMU: [(10.0, 10.2), (20.0, 21.0)], Group.WHEELS: [(40.0, 40.5)]})
    pieces, gaps = split_at_gaps(log)
    assert len(pieces) == 3  # the 0.2 s hole is no restart gap
    assert gaps == pytest.approx([1.0, 0.5], abs=0.06)
    for group, chunk in log.items():  # every row in exactly one piece, in order
        joined = np.concatenate([p[group].t_ns for p in pieces])
        np.testing.assert_array_equal(joined, chunk.t_ns)
    imu_starts = [int(p[Group.IMU].t_ns[0]) for p in pieces[1:]]
    t_imu = log[Group.IMU].t_ns
    assert imu_starts[0] == int(t_imu[np.flatnonzero(np.diff(t_imu) > 0.35e9)[0] + 1])
    assert int(pieces[2][Group.WHEELS].t_ns[0]) > int(pieces[1][Group.WHEELS].t_ns[-1]) + 0.35e9
    assert (
        len(split_at_gaps(holed({Group.CMD: [(5.0, 15.0)]}))[0]) == 1
    )  # a silent command topic is no gap


def test_cli_calibrate_says_which_logs_it_cut_at_a_gap_and_fits_as_without_it(
    sim_bag: Path, tmp_path: Path
) -> None:
    holed = holed_copy(sim_bag, tmp_path / "holed.bag", "/imu/data", (30.0, 31.0))
    runner = CliRunner()
    _register_all()
    outs = {}
    for name, log in (("plain", sim_bag), ("holed", holed)):
        out = tmp_path / f"{name}.toml"
        res = runner.invoke(app, ["calibrate", str(log), "--out", str(out), "--partial"])
        assert res.exit_code == 0, res.output
        outs[name] = (res.output, tomllib.loads(out.read_text()))
    output, doc = outs["holed"]
    (line,) = doc["meta"]["split_at_gaps"]
    assert line.startswith("holed.bag: 1 wheel/IMU gap(s) over 0.35 s (largest 1.01 s)")
    assert f"  data gaps: {line}" in output
    assert "split_at_gaps" not in outs["plain"][1]["meta"]
    plain_kf, holed_kf = outs["plain"][1]["odometry_kf"], doc["odometry_kf"]
    for key in ("vx_driving_peak", "vx_driving_sigma", "dz_driving_peak"):
        assert holed_kf[key] == pytest.approx(plain_kf[key], rel=0.15), key
