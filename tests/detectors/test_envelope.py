"""What a calibration covered (mowerwatch.detectors.envelope): fitted by ``odometry_kf``,
printed by ``calibrate``, and the time a replay spends beyond it, with the alarms that began
there, as one warning."""

from __future__ import annotations

import numpy as np

from mowerwatch.calibration import calibrate_logs
from mowerwatch.config import split_detector_table
from mowerwatch.detectors.envelope import Envelope, EnvelopeTally
from mowerwatch.detectors.odometry import MODES, OdometryKalmanDetector
from tests.detectors.detkit import run, sim_log

RATE_HZ = 18.0
DRIVING = MODES.index("driving")


def _cruise() -> Envelope:
    """A calibration that only cruised, at 0.8-1.0 m/s and gentle turns, never stood."""
    n = 3600
    rng = np.random.default_rng(1)
    speed = rng.uniform(0.8, 1.0, n)
    yaw = rng.uniform(-0.2, 0.2, n)
    mode = np.full(n, DRIVING, dtype=np.int64)
    mode[:40] = MODES.index("starting")
    return Envelope.fit(speed, yaw, mode, MODES, DRIVING, RATE_HZ)


def test_the_envelope_holds_the_driving_it_saw_and_names_what_it_did_not() -> None:
    env = _cruise()
    assert 0.8 <= env.speed_min_m_s < 0.81 and 0.99 < env.speed_max_m_s <= 1.0
    assert 0.19 < env.yaw_rate_max_rad_s <= 0.2
    assert env.missing_modes(RATE_HZ) == ["standing"]
    assert Envelope.from_table(env.to_table(), MODES) == env
    assert Envelope.from_table({}, MODES) is None  # a calibration written before
    speed = np.array([0.9, 0.3, 2.0, 0.9, 0.0, 0.9, 1.2])
    yaw = np.array([0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.28])
    mode = np.array([DRIVING] * 4 + [MODES.index("standing")] + [DRIVING] * 2)
    # inside, slower, faster, turning faster, standing (never calibrated), inside, inside
    # (1.2 m/s and 0.28 rad/s are within the margin)
    assert env.reasons(speed, yaw, mode, DRIVING, RATE_HZ).tolist() == [0, 2, 3, 4, 1, 0, 0]
    text = env.describe(RATE_HZ)
    assert "standing: none" in text and "0.80-1.00 m/s" in text and "0.20 rad/s" in text


def test_the_tally_judges_an_onset_by_the_motion_before_it() -> None:
    """A lift spins the wheels beyond anything calibrated: the onset's own samples are
    outside, the half second before it is not, and the alarm is not blamed on the
    calibration. A stop the calibration never saw is, and the warning says so."""
    tally = EnvelopeTally(_cruise(), RATE_HZ)
    n = 180
    reasons = np.zeros(n, dtype=np.int64)
    judged = np.ones(n, dtype=bool)
    onsets = np.zeros(n, dtype=bool)
    reasons[50:60] = 3  # the wheels spin up with the lift ...
    onsets[52] = True  # ... which the detector finds 2 samples in
    reasons[100:170] = 1  # a stop
    onsets[150] = True  # an alarm well into it
    for part in (slice(0, 51), slice(51, 120), slice(120, n)):  # cut anywhere
        tally.update(reasons[part], judged[part], onsets[part])
    assert (tally.onsets, tally.onsets_outside) == (2, 1)
    (line,) = tally.warnings("odometry_kf")
    assert line.startswith("odometry_kf: 44.4 % of the time (4.4 s: ")
    assert "1 of its 2 alarms began there" in line
    quiet = EnvelopeTally(_cruise(), RATE_HZ)
    quiet.update(np.zeros(n, dtype=np.int64), judged, onsets)
    assert quiet.warnings("odometry_kf") == []


def test_a_calibration_without_stops_warns_about_a_replay_that_stops() -> None:
    """``fault_free_flat`` stands for half a second only; replaying mowing with standing
    pauses through its calibration is extrapolation there, and the detector says how much.
    The same calibration on another flat log stays silent; calibrate prints the gap."""
    from mowerwatch.cli.calibrate import _envelope_lines

    flat = sim_log("fault_free_flat", 60.0, 3)[0]
    doc = calibrate_logs([flat], detectors=["odometry_kf"], strict=False)
    cal, settings = split_detector_table(dict(doc["odometry_kf"]), "odometry_kf")

    def warnings(scenario: str, seed: int) -> list[str]:
        det = OdometryKalmanDetector(calibration=cal, **settings)
        run(det, sim_log(scenario, 60.0, seed)[0])
        return det.run_warnings()

    assert warnings("fault_free_flat", 4) == []
    (line,) = warnings("fault_free_mowing", 5)
    assert line.startswith("odometry_kf: ") and "a motion mode not calibrated" in line
    assert "standing: 0.5 s, too little" in line
    lines = _envelope_lines(doc)
    assert lines[0].startswith("  odometry_kf covered: standing: 0.5 s, too little, driving")
    assert lines[1].startswith("  warning: odometry_kf: the logs hold no standing")
    assert OdometryKalmanDetector().run_warnings() == []  # uncalibrated: no envelope
