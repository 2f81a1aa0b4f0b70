"""Outputs are written whole or not at all, one writer at a time, never over an input."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from mowerwatch.errors import OutputError
from mowerwatch.outputs import AtomicOutput, atomic_write_text, check_outputs


def test_an_atomic_write_replaces_the_target_and_leaves_no_partial_file(tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    target.write_text("old")
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_a_failure_inside_the_write_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "out.rrd"
    target.write_bytes(b"good recording")
    with pytest.raises(RuntimeError), AtomicOutput(target) as partial:
        partial.write_bytes(b"half")
        raise RuntimeError("replay failed")
    assert target.read_bytes() == b"good recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.rrd"]


def test_a_full_disk_at_rename_is_a_clear_error_and_the_old_file_survives(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "mower.toml"
    target.write_text("old = 1\n")

    def full(src: object, dst: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OutputError, match="no space left"):
        atomic_write_text(target, "new = 2\n")
    assert target.read_text() == "old = 1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mower.toml"]


def test_a_second_writer_of_the_same_target_is_refused_while_the_first_writes(
    tmp_path: Path,
) -> None:
    target = tmp_path / "out.rrd"
    first = AtomicOutput(target)
    first.open()
    try:
        with pytest.raises(OutputError, match="another process is writing"):
            AtomicOutput(target).open()
    finally:
        first.abort()
    AtomicOutput(target).open()  # free again once the first is done


def test_outputs_that_are_inputs_or_each_other_or_folders_are_refused(tmp_path: Path) -> None:
    log = tmp_path / "in.bag"
    log.write_bytes(b"x")
    with pytest.raises(OutputError, match="is the input"):
        check_outputs([log], {"--report": tmp_path / "." / "in.bag"})
    with pytest.raises(OutputError, match="name the same file"):
        check_outputs([log], {"--save": tmp_path / "a.rrd", "--report": tmp_path / "a.rrd"})
    with pytest.raises(OutputError, match="is a directory"):
        check_outputs([log], {"--report": tmp_path})
    check_outputs([log], {"--save": tmp_path / "a.rrd", "--report": None})


def test_an_output_that_cannot_be_created_is_refused_and_the_probe_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match=r"cannot write --report .*is not a folder"):
        check_outputs([], {"--report": tmp_path / "file" / "sub" / "r.json"})
    check_outputs([], {"--report": tmp_path / "new" / "deeper" / "r.json"})  # folders to be made
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # nothing made, no probe left

    real_open = os.open

    def read_only(path: object, flags: int, mode: int = 0o777) -> int:
        if flags & os.O_CREAT:
            raise OSError(errno.EROFS, "Read-only file system")
        return real_open(path, flags, mode)  # type: ignore[arg-type]

    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(OutputError, match=r"cannot write --save .*read-only file system"):
        check_outputs([], {"--save": tmp_path / "out.rrd"})
