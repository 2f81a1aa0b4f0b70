"""mower.toml: the tiny TOML writer round-trips through tomllib; reading errors are clear."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from mowerwatch.config import detector_table, dumps_toml, load_config, write_config
from mowerwatch.errors import ConfigError


def test_tables_round_trip_through_tomllib(tmp_path: Path) -> None:
    doc = {
        "meta": {"tool": "mowerwatch", "inputs": ["a b.bag", 'q"uote\\.mcap'], "n": 3},
        "pitch_current_static": {
            "a": 0.0131,
            "a_unit": "A/N",
            "a_stderr": 1.234e-05,
            "tiny": 5e-324,
            "big": 1e300,
            "flag": True,
            "neg": -2.5,
            "whole": 2.0,
            "nan_ok": math.nan,
            "inf_ok": math.inf,
            "name with space": "x\ny",
            "sub": {"k": 1},
        },
    }
    path = tmp_path / "mower.toml"
    write_config(path, doc)
    back = tomllib.loads(path.read_text())
    table = back["pitch_current_static"]
    for key in ("a", "a_stderr", "tiny", "big", "neg", "whole"):
        assert table[key] == doc["pitch_current_static"][key]
        assert type(table[key]) is float
    assert math.isnan(table["nan_ok"]) and table["inf_ok"] == math.inf
    assert table["flag"] is True and table["name with space"] == "x\ny"
    assert table["sub"] == {"k": 1}
    assert back["meta"] == doc["meta"]
    loaded = load_config(path)
    assert loaded["meta"] == back["meta"] and loaded["pitch_current_static"]["a"] == 0.0131


def test_a_value_toml_cannot_hold_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"meta\.when"):
        dumps_toml({"meta": {"when": object()}})


def test_missing_or_broken_config_files_raise_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[meta\nx = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    flat = tmp_path / "flat.toml"
    flat.write_text("a = 1\n")
    with pytest.raises(ConfigError, match="must be tables"):
        load_config(flat)


def test_detector_table_returns_a_copy_or_none() -> None:
    config = {"standstill": {"gyro_x_sigma": 0.002}}
    table = detector_table(config, "standstill")
    assert table == {"gyro_x_sigma": 0.002} and table is not config["standstill"]
    assert detector_table(config, "pitch_current_static") is None
    assert detector_table(None, "standstill") is None


def test_a_tuned_table_carries_its_evaluation_into_the_replay(tmp_path: Path) -> None:
    from mowerwatch.config import split_detector_table
    from mowerwatch.engine.setup import make_detectors
    from mowerwatch.errors import ConfigError
    from mowerwatch.signals import GROUP_FIELDS

    table = {"threshold_scale": 2.5, "evaluation": "gaussian", "alpha": 0.05}
    cal, settings = split_detector_table(table, "standstill")
    assert cal is None and settings == table
    available = {g: f for g, f in GROUP_FIELDS.items()}
    (det,), _ = make_detectors(available, {"standstill": table}, ["standstill"])
    got = det.settings()
    assert (got["threshold_scale"], got["evaluation"], got["alpha"]) == (2.5, "gaussian", 0.05)
    for bad in ({"evaluation": "median"}, {"alpha": 1.5}, {"alpha": True}):
        with pytest.raises(ConfigError):
            split_detector_table(bad, "standstill")
