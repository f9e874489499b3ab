"""Atomic file writes: a reader, or a run interrupted half-way, sees the old file or the new
one, never a part of it.

The content goes to a temporary file beside the target, is flushed to disk, gets the target's
permissions (those of the file it replaces, else what the process's umask gives a new file:
``rw-r--r--`` under the usual 022, not the owner-only mode of a temporary file) and is then
moved over the target with :func:`os.replace`. A path that is a symbolic link writes the file
it points to (the link stays a link).  A target in a folder that does not exist is refused
with a :class:`MissingFolderError` naming the folder, before anything is written.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from typing import BinaryIO

from cabbage.errors import CabbageError

__all__ = ["MissingFolderError", "atomic_write", "atomic_write_text", "new_file_mode",
           "probe_folder", "writable_problem"]


class MissingFolderError(CabbageError, FileNotFoundError):
    """An atomic write into a folder that does not exist.

    A :class:`~cabbage.errors.CabbageError`, so a command reports it in one line (exit status
    2), and a :class:`FileNotFoundError`, so callers that turn an :class:`OSError` into their
    own error keep doing so: ``strerror`` is ``"directory '<folder>' does not exist"`` and
    ``filename`` the target.

    Parameters
    ----------
    path : str
        The file that was to be written.
    folder : str
        Its folder, the one that does not exist.
    """

    def __init__(self, path: str, folder: str) -> None:
        super().__init__(errno.ENOENT, f"directory {folder!r} does not exist", path)
        self.folder = folder

    def __str__(self) -> str:
        return f"cannot write {os.path.basename(self.filename) or self.filename!r}: {self.strerror}"

    def __reduce__(self):  # (the OSError default would call __init__ with its own arguments)
        return type(self), (self.filename, self.folder)


def new_file_mode() -> int:
    """The permission bits a newly created file gets under the process's umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | os.PathLike[str], fill: Callable[[BinaryIO], None]) -> None:
    """Write the bytes ``fill(fh)`` writes into ``fh`` to ``path``, atomically.

    Raises
    ------
    MissingFolderError
        The folder does not exist (an :class:`OSError` too; nothing is written).
    OSError
        The folder is not writable (nothing is left behind), or ``fill`` failed on the disk;
        any exception of ``fill`` propagates after the temporary file is removed.
    """
    target = os.path.realpath(os.fspath(path))  # through a symbolic link, to its file
    folder = os.path.dirname(target)
    if not os.path.exists(folder):
        raise MissingFolderError(os.fspath(path), folder)
    fd, tmp = tempfile.mkstemp(dir=folder,
                               prefix="." + os.path.basename(target) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fill(fh)
            fh.flush()
            os.fsync(fh.fileno())
        mode = os.stat(target).st_mode & 0o777 if os.path.exists(target) else new_file_mode()
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    data = text.encode("utf-8")
    atomic_write(path, lambda fh: fh.write(data))


def writable_problem(path: str | os.PathLike[str]) -> str | None:
    """Why :func:`atomic_write` could not write ``path``, or None: checked before a long run
    by creating (and removing) a temporary file where the real one will go."""
    target = os.path.realpath(os.fspath(path))
    folder = os.path.dirname(target)
    if os.path.isdir(target):
        return "it is a folder"
    if not os.path.isdir(folder):
        return f"folder {folder} does not exist"
    try:
        probe_folder(folder)
    except OSError as err:
        return f"folder {folder} is not writable ({err.strerror or err})"
    return None


def probe_folder(folder: str | os.PathLike[str]) -> None:
    """Create and remove a temporary file in ``folder``; raises :class:`OSError` when that
    cannot be done (what :func:`atomic_write` needs there)."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".write-test.", suffix=".tmp")
    os.close(fd)
    os.unlink(tmp)
