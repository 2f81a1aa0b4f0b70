"""Fuzzing: a corrupted log replays with every message accounted for, or is one ERROR line
and exit 2 -- never a traceback, never a silent loss (long runs: scripts/fuzz_logs.py)."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from tests.fuzzing import check_replay, corrupt, make_base_logs


@pytest.fixture(scope="module")
def base_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return make_base_logs(tmp_path_factory.mktemp("fuzzbase"))


@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(seed=st.integers(0, 2**32 - 1), which=st.integers(0, 1))
def test_a_corrupted_log_is_replayed_and_accounted_for_or_refused_in_one_line(
    base_logs: list[Path], tmp_path_factory: pytest.TempPathFactory, seed: int, which: int
) -> None:
    src = base_logs[which]
    data, how = corrupt(src.read_bytes(), random.Random(seed))
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / f"case{src.suffix}"
    path.write_bytes(data)
    problem = check_replay(path, folder / "report.json")
    assert problem is None, f"{src.name}, {how}: {problem}"


@pytest.mark.parametrize(
    "content",
    [
        b"\x89MCAP0\r\n",
        b"\x89MCAP0\r\n" + b"\x00" * 40,
        b"#ROSBAG V2.0\n",
        b"#ROSBAG V2.0\n" + b"\xff" * 64,
    ],
)
def test_a_file_holding_only_a_magic_is_one_error_line(tmp_path: Path, content: bytes) -> None:
    suffix = ".mcap" if content.startswith(b"\x89MCAP") else ".bag"
    path = tmp_path / f"m{suffix}"
    path.write_bytes(content)
    assert check_replay(path, tmp_path / "r.json") is None


def test_a_swapped_block_that_makes_a_record_length_huge_is_one_error_line(
    base_logs: list[Path], tmp_path: Path
) -> None:
    # found by hypothesis: the swap puts ~2.4 GB into a ROS1 record's data length
    b = bytearray(base_logs[0].read_bytes())
    size, i, j = 1770, 3272, 322994
    b[i : i + size], b[j : j + size] = b[j : j + size], b[i : i + size]
    path = tmp_path / "swapped.bag"
    path.write_bytes(bytes(b))
    assert check_replay(path, tmp_path / "r.json") is None


def test_the_simulators_mcap_has_chunk_crcs_so_an_altered_payload_byte_is_refused(
    base_logs: list[Path], tmp_path: Path
) -> None:
    mcap = base_logs[1]
    b = bytearray(mcap.read_bytes())
    pos, crcs, first_chunk = 8, [], None
    while pos + 9 <= len(b):
        op, size = b[pos], int.from_bytes(b[pos + 1 : pos + 9], "little")
        if op == 0x06:
            crcs.append(int.from_bytes(b[pos + 33 : pos + 37], "little"))
            first_chunk = first_chunk if first_chunk is not None else pos
        if op in (0x0F, 0x02):
            break
        pos += 9 + size
    assert crcs and all(crcs), crcs  # every chunk carries its CRC32
    assert first_chunk is not None
    b[first_chunk + 9 + 24 + 4 + 300] ^= 0x10  # one bit inside the chunk's records
    path = tmp_path / "altered.mcap"
    path.write_bytes(bytes(b))
    result = CliRunner().invoke(get_app(), ["replay", str(path)])
    assert result.exit_code == 2 and "checksum" in result.stderr, result.stderr
