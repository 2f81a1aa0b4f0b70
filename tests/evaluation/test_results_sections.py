"""docs/results.md as sections: one regenerated, the others kept (scripts/results_sections.py,
scripts/reproduce_results.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def _load(name: str) -> ModuleType:
    if str(SCRIPTS) not in sys.path:
        sys.path.insert(0, str(SCRIPTS))
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def sections() -> ModuleType:
    return _load("results_sections")


@pytest.fixture(scope="module")
def results() -> ModuleType:
    return _load("reproduce_results")


def test_one_section_is_replaced_and_the_others_kept(sections: ModuleType, tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    sections.write_sections(page, {"thesis": "## thesis v1\n", "quiet": "## quiet v1\n"})
    sections.write_sections(page, {"quiet": "## quiet v2\n"})
    text = page.read_text()
    found = sections.read_sections(text)
    assert found["thesis"] == "## thesis v1\n"
    assert found["quiet"] == "## quiet v2\n"
    assert "Section `mowing` not generated yet" in found["mowing"]
    # page order follows SECTIONS whatever the order of generation
    assert text.index("thesis v1") < text.index("not generated yet") < text.index("quiet v2")


def test_an_unknown_section_is_refused(sections: ModuleType, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown results sections: bogus"):
        sections.write_sections(tmp_path / "r.md", {"bogus": "x"})


def test_sections_option_keeps_page_order_and_rejects_unknown_names(results: ModuleType) -> None:
    assert results.parse_sections("quiet,mowing") == ["mowing", "quiet"]
    assert results.parse_sections("all") == ["thesis", "mowing", "quiet", "sweep", "layouts"]
    with pytest.raises(SystemExit, match="unknown nope"):
        results.parse_sections("mowing,nope")


def test_sweep_section_says_it_is_skipped_while_the_script_is_missing(
    results: ModuleType, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(results, "SWEEP_SCRIPT", tmp_path / "missing.py")
    args = results.argparse.Namespace(work=tmp_path, sweep_args="")
    text = results.run_sweep(args, "cmd")
    assert text.startswith("## 7. Mower parameter sweep") and "_Skipped:" in text


def test_quiet_section_renders_rates_per_terrain(results: ModuleType) -> None:
    doc = {
        "hours": {"gentle": 2.0, "rough": 2.0, "all": 4.0},
        "detectors": ["standstill", "combined"],
        "false_alarms": {
            "gentle": {"combined": 0},
            "rough": {"standstill": 3, "combined": 4},
            "all": {"standstill": 3, "combined": 4},
        },
        "situations": {"standstill": {"standing": 3}, "combined": {"standing": 3, "turn": 1}},
        "situation_names": ["turn", "standing"],
        "blind_h": {
            "gentle": {"standstill": 1.0, "combined": 0.1},
            "rough": {"standstill": 1.5, "combined": 0.2},
            "all": {"standstill": 2.5, "combined": 0.3},
        },
        "calibration_min": 10.0,
        "hours_per_terrain": 2.0,
        "log_hours": 1.0,
        "workers": 1,
        "wall_s": 60.0,
    }
    text = results.quiet_markdown(doc, "stamp")
    assert "| rough | 2.00 | 1.50 (3) | 2.00 (4) |" in text
    assert "| all | 4.00 | 0.75 (3) | 1.00 (4) |" in text
    assert "| `combined` | 1 | 3 |" in text
    assert "`combined`: 4 false alarms, 1.00 per hour" in text
    assert "| rough | 75.0 | 10.0 |" in text  # blind % of the terrain's hours
    assert "Further draws" not in text
    doc["seed_base"] = 1000
    doc["further_draws"] = {"9000": {"gentle": 1, "rough": 0, "hours": 4.0}}
    text = results.quiet_markdown(doc, "stamp")
    assert "| 1000+ | 4.0 | 0 | 4 | 4 (1.00/h) |" in text
    assert "| 9000+ | 4.0 | 1 | 0 | 1 (0.25/h) |" in text
    assert "| pooled | 8.0 | 1 | 4 | 5 (0.62/h) |" in text
    assert "pooled give 0.62 per hour (target <= 0.1: **not met**)" in text


def test_quiet_job_counts_false_alarms_as_the_benchmark_does(results: ModuleType) -> None:
    import bench_quiet_hours as bench  # on sys.path through reproduce_results

    config = bench.calibrate(["rough"], 1.0)
    job = ("rough", 1200, 120.0, config)
    ours, theirs = results.quiet_job(job), bench.run_one(job)
    assert ours["false_alarms"] == theirs["false_alarms"]
    assert ours["situations"] == theirs["situations"]
    assert ours["hours"] == theirs["hours"]
    blind = ours["blind_h"]
    assert 0.0 < blind["pitch_current_static"] < ours["hours"]  # blind in turns and pauses
    assert blind[bench.COMBINED] <= min(blind[n] for n in ("pitch_current_static", "standstill"))
