"""Durable files: the one way fieldnav replaces a file, so a crash at any instant leaves the old
file or the whole new one, never a part (temporary file in the same directory, fsync, rename,
fsync of the directory so the rename itself survives a power cut)."""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from fieldnav.core.errors import FieldnavError

_WHY = {
    errno.ENOSPC: "no space left on the device (the disk is full)",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.EROFS: "the filesystem is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EISDIR: "it is a directory",
    errno.ENOTDIR: "a part of its path is a file, not a directory",
    errno.EEXIST: "a part of its path is a file, not a directory",
    errno.ENAMETOOLONG: "the name is too long",
}


def output_error(path: Path, exc: OSError, what: str = "cannot be written") -> FieldnavError:
    """One sentence naming the output ``path`` and why the system refused it (disk full,
    read-only, a directory in the way ...), instead of an OSError traceback."""
    why = _WHY.get(exc.errno or 0) or exc.strerror or str(exc)
    return FieldnavError(f"{path}: {what}: {why}")


def fsync_dir(directory: Path) -> None:
    """Make a create or rename in ``directory`` durable (best effort: not every platform lets
    a directory be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically and durably; a refusal of the system (disk
    full, read-only, a directory in the way) is one :class:`FieldnavError` naming ``path``."""
    atomic_write_all([(path, data)])


def atomic_write_all(files: list[tuple[Path, bytes]],
                     before_rename: Callable[[], None] | None = None) -> None:
    """Write several files as one output: every file's data goes to a temporary file beside
    it first (fsync'd), and only when all are on disk are they renamed into place. A disk
    that fills on the second file, or a directory where one is to go, leaves none of them and
    no old file replaced, so a retry finds the directory as it was. ``before_rename`` runs
    once all are on disk, before the first rename (a caller's marker for that short step)."""
    for path, _ in files:  # found before anything is written, not halfway through renaming
        if path.is_dir():
            raise output_error(path, OSError(errno.EISDIR, "Is a directory"))
    temps: list[tuple[Path, Path]] = []
    renamed = 0
    try:
        for path, data in files:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp",
                                           dir=path.parent)
            except OSError as exc:
                raise output_error(path, exc) from None
            temps.append((Path(tmp), path))
            try:
                os.chmod(tmp, 0o644)
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
            except OSError as exc:
                raise output_error(path, exc) from None
        if before_rename is not None:
            before_rename()
        for tmp_path, path in temps:
            try:
                os.replace(tmp_path, path)
            except OSError as exc:
                raise output_error(path, exc) from None
            renamed += 1
    finally:
        for tmp_path, _ in temps[renamed:]:
            tmp_path.unlink(missing_ok=True)  # those not renamed: an error or an interrupt
    for parent in dict.fromkeys(path.parent for path, _ in files):
        fsync_dir(parent)


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))
