"""Atomic file writes (vampc/_io.py): a file is absent, old or whole, never truncated."""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Any

import pytest

from vampc._io import (
    TEMP_SUFFIX,
    atomic_open,
    atomic_write_bytes,
    atomic_write_text,
    default_mode,
)


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_write_text_and_bytes(tmp_path: Path) -> None:
    text = tmp_path / "a.txt"
    assert atomic_write_text(text, "héllo\nwörld\n") == text
    assert text.read_bytes() == "héllo\nwörld\n".encode()
    data = tmp_path / "b.bin"
    atomic_write_bytes(data, b"\x00\x01\xff")
    assert data.read_bytes() == b"\x00\x01\xff"
    assert _names(tmp_path) == ["a.txt", "b.bin"]  # no temporary file left


def test_text_mode_writes_newlines_as_is(tmp_path: Path) -> None:
    path = tmp_path / "a.csv"
    with atomic_open(path, "w", encoding="ascii") as f:
        f.write("t,q_0\n0,1\n")
    assert path.read_bytes() == b"t,q_0\n0,1\n"


def test_the_file_gets_the_mode_of_an_ordinary_write(tmp_path: Path) -> None:
    ordinary = tmp_path / "ordinary.txt"
    ordinary.write_text("x")
    atomic = atomic_write_text(tmp_path / "atomic.txt", "x")
    assert stat.S_IMODE(atomic.stat().st_mode) == stat.S_IMODE(ordinary.stat().st_mode)
    assert stat.S_IMODE(atomic.stat().st_mode) == default_mode()
    folder = tmp_path / "folder"
    folder.mkdir()
    assert stat.S_IMODE(folder.stat().st_mode) == default_mode(folder=True)


def test_replace_is_a_rename_a_reader_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "metrics.json"
    atomic_write_text(path, "old content\n")
    with path.open(encoding="utf-8") as reader:
        atomic_write_text(path, "new content, longer than the old one\n")
        assert reader.read() == "old content\n"  # the old inode, whole
    assert path.read_text(encoding="utf-8") == "new content, longer than the old one\n"


@pytest.mark.parametrize("error", [RuntimeError("disk on fire"), KeyboardInterrupt()])
def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(
    tmp_path: Path, error: BaseException
) -> None:
    path = tmp_path / "trajectory.csv"
    atomic_write_text(path, "t\n0\n")
    with pytest.raises(type(error)), atomic_open(path, "w") as f:
        f.write("t\n0\n0.001\n")
        f.flush()
        # a temporary file beside the destination holds the partial content
        (temp,) = [p for p in tmp_path.iterdir() if p.name.endswith(TEMP_SUFFIX)]
        assert temp.name.startswith(".trajectory.csv.")
        assert temp.read_text() == "t\n0\n0.001\n"
        raise error
    assert path.read_text() == "t\n0\n"
    assert _names(tmp_path) == ["trajectory.csv"]


def test_a_write_that_fails_leaves_no_file_when_there_was_none(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), atomic_open(tmp_path / "figure.png") as f:
        f.write(b"\x89PNG half")
        raise RuntimeError("savefig failed")
    assert _names(tmp_path) == []


def test_only_whole_file_modes(tmp_path: Path) -> None:
    mode: Any = "a"
    with pytest.raises(ValueError, match="whole files"), atomic_open(tmp_path / "a", mode):
        pass
    assert _names(tmp_path) == []


def test_a_missing_folder_is_an_os_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        atomic_write_text(tmp_path / "nowhere" / "a.txt", "x")
