"""Atomic file writes: a file is either absent, its old content, or its whole new content.

Every file vampc writes (``trajectory.csv``, ``metrics.json``, ``scenario.yaml``, figures,
``comparison.{md,json}``, ``bench.json``, the HTML replay) goes through :func:`atomic_open`,
:func:`atomic_write_text` or :func:`atomic_write_bytes`: the content is written to a temporary
file in the same folder (``.NAME.XXXX.tmp``), flushed and ``fsync``-ed, then renamed over the
destination with :func:`os.replace` (atomic on POSIX within one file system), and the folder is
``fsync``-ed so that the rename survives a crash. If writing fails or is interrupted
(``KeyboardInterrupt`` included), the temporary file is removed and the destination is untouched.
A ``SIGKILL`` or a power cut can leave a ``.NAME.*.tmp`` file behind, never a truncated ``NAME``.

The module imports nothing from vampc, so that any layer may use it.
"""

from __future__ import annotations

import contextlib
import functools
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, Literal

__all__ = [
    "TEMP_SUFFIX",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "default_mode",
    "fsync_dir",
]

#: Suffix of the temporary files (``.NAME.XXXX.tmp``) that :func:`atomic_open` renames into place.
TEMP_SUFFIX = ".tmp"


@functools.cache
def _umask() -> int:
    umask = os.umask(0o022)  # read the umask (there is no getter) and put it back
    os.umask(umask)
    return umask


def default_mode(*, folder: bool = False) -> int:
    """The permission bits ``open()`` / ``mkdir()`` give a new file / folder: ``0o666`` /
    ``0o777`` less the process umask (read once).

    ``tempfile.mkstemp`` / ``mkdtemp`` create them with ``0o600`` / ``0o700``; the files and
    folders vampc renames into place get the ordinary modes instead.
    """
    return (0o777 if folder else 0o666) & ~_umask()


def fsync_dir(folder: str | Path) -> None:
    """``fsync`` a folder, so that the renames and creations inside it are durable.

    Best effort: file systems that cannot ``fsync`` a folder are ignored.
    """
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(
    path: str | Path, mode: Literal["w", "wb"] = "wb", *, encoding: str = "utf-8"
) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on leaving the block, rename it to ``path``.

    ``with atomic_open(path, "w") as f: f.write(text)``: on a normal exit the file is flushed,
    ``fsync``-ed and renamed over ``path`` (:func:`os.replace`), then the folder is ``fsync``-ed;
    if the block raises (or is interrupted), the temporary file is removed, ``path`` keeps its old
    content (or stays absent) and the exception propagates.

    Args:
        path: The destination file; its folder must exist.
        mode: ``"wb"`` (binary, the default) or ``"w"`` (text, with ``encoding``, ``\\n`` line
            ends).
        encoding: The text encoding of mode ``"w"``.

    Yields:
        The open temporary file.

    Raises:
        OSError: If the temporary file cannot be created, written or renamed.
        ValueError: For a mode other than ``"w"`` or ``"wb"``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode 'w' or 'wb', got {mode!r}")
    dest = Path(path)
    fd, tmp_name = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=TEMP_SUFFIX)
    tmp = Path(tmp_name)
    try:
        os.fchmod(fd, default_mode())
        if mode == "w":
            file: IO[Any] = os.fdopen(fd, "w", encoding=encoding, newline="\n")
        else:
            file = os.fdopen(fd, "wb")
    except BaseException:
        os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    try:
        with file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(dest.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_open`); returns ``path``."""
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_open`, ``\\n`` line ends); returns
    ``path``."""
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)
    return Path(path)
