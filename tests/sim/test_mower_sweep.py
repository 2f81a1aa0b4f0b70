"""scripts/mower_sweep.py --quick: the table's structure and that its figures are computed."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "mower_sweep.py"


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("mower_sweep", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["mower_sweep"] = mod  # dataclasses resolve their module by name
    spec.loader.exec_module(mod)
    return mod


def test_quick_sweep_writes_a_table_of_computed_figures(tmp_path: Path) -> None:
    sweep = _load()
    md_path, json_path = tmp_path / "sweep.md", tmp_path / "sweep.json"
    assert sweep.main(["--quick", "--md", str(md_path), "--json", str(json_path)]) == 0
    md = md_path.read_text()
    assert md.startswith("### Mower sweep")
    rows = [ln for ln in md.splitlines() if ln.startswith("| ")]
    head = sweep.TABLE_HEAD
    assert rows.count(head) == 2  # the sweep and the unseen mower
    n_cols = head.count("|") - 1
    table = [r for r in rows if r.count("|") - 1 == n_cols and r != head]
    names = [r.split("|")[1].strip() + "/" + r.split("|")[2].strip() for r in table]
    assert names == [
        "baseline/own",
        "imu_x+0.10/own",
        "imu_x+0.10/baseline",
        "unseen/own",
        "unseen/baseline",
    ]
    doc = json.loads(json_path.read_text())
    for v in [*doc["variants"], doc["unseen"]]:
        own = v["own"]
        # computed from replays: events were simulated and scored, fault-free time counted
        assert own["n_events"] > 0
        assert 0 <= own["detected"] <= own["n_events"]
        assert sum(n for _, n in own["case_detected"].values()) == own["n_events"]
        assert own["fault_free_h"] > 0
        assert own["detected"] == 0 or own["delay_median_s"] is not None
    imu = doc["variants"][1]
    assert imu["variant"]["overrides"] == {"imu_offset_x_m": 0.1}
    assert imu["baseline_calibration"]["n_events"] == imu["own"]["n_events"]
    assert imu["needs_own_calibration"]["needs"] in (True, False)
    assert doc["unseen"]["variant"]["terrain"] == "steep_rough"
    # the same figures in the markdown: the baseline's own row shows its event count
    base_row = table[0].split("|")
    assert int(base_row[3]) == doc["variants"][0]["own"]["n_events"]


def test_unseen_mower_is_one_fixed_draw_inside_the_model() -> None:
    sweep = _load()
    a, b = sweep.draw_unseen(), sweep.draw_unseen()
    assert a == b  # seeded: the same mower every time
    assert a.overrides != sweep.draw_unseen(1).overrides
    assert set(a.overrides) >= {
        "mass_kg",
        "torque_constant_nm_a",
        "pid_kp_a_s_rad",
        "pid_ki_a_rad",
        "imu_offset_x_m",
        "wheel_ticks_per_rev",
        "terrain_scale",
    }


def test_unknown_variant_is_one_error_line(capsys: pytest.CaptureFixture[str]) -> None:
    sweep = _load()
    assert sweep.main(["--quick", "--variant", "tank"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("ERROR: unknown variant(s) tank")
