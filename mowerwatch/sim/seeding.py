"""Random streams of a simulated run, derived from ``(seed, scenario, stream)``.

Every random draw of the simulator comes from one of the named streams below. A stream's
generator is seeded with the entropy ``[seed, crc32(scenario), stream key]``, so

* the same ``(scenario, seed)`` always gives the same draws (byte-identical logs), and
* two different scenarios with the same seed get independent draws (no shared sensor noise,
  terrain or event timing between e.g. ``lift_front_standing`` seed 0 and
  ``collision_standing`` seed 0), and
* the streams of one run are independent of each other: drawing more events does not shift
  the sensor noise.

``zlib.crc32`` is stable across Python runs and platforms (unlike ``hash``).

>>> a = rng_for(0, "fault_free_standing", "imu").standard_normal()
>>> b = rng_for(0, "fault_free_standing", "imu").standard_normal()
>>> a == b
True
"""

from __future__ import annotations

import zlib
from typing import Literal

import numpy as np

Stream = Literal["plan", "terrain", "imu", "wheel", "grass", "bias", "log"]
"""Names of the random streams: ``plan`` (commands and events), ``terrain`` (hills, roots,
tussocks), ``imu`` (IMU white noise), ``wheel`` (wheel speed and current noise), ``grass``
(grass drag), ``bias`` (IMU biases, yaw drift), ``log`` (receive-time jitter)."""

STREAM_KEYS: dict[str, int] = {
    "plan": 0x5CE7,
    "terrain": 0x7E4A,
    "imu": 0x1A0,
    "wheel": 0x1A1,
    "grass": 0x1A2,
    "bias": 0x1A3,
    "log": 0x1A4,
}
"""Stream name -> fixed integer mixed into its seed (never change one: it would change every
simulated log)."""


def scenario_key(scenario: str) -> int:
    """Stable 32-bit key of a scenario name (CRC-32 of its UTF-8 bytes)."""
    return zlib.crc32(scenario.encode("utf-8"))


def seed_sequence(seed: int, scenario: str, stream: Stream) -> np.random.SeedSequence:
    """The seed sequence of one stream of run ``(scenario, seed)``; ``seed`` must be >= 0."""
    return np.random.SeedSequence([seed, scenario_key(scenario), STREAM_KEYS[stream]])


def rng_for(seed: int, scenario: str, stream: Stream) -> np.random.Generator:
    """A fresh generator for one stream of run ``(scenario, seed)``."""
    return np.random.default_rng(seed_sequence(seed, scenario, stream))
