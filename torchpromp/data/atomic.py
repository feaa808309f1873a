"""The one atomic, umask-safe file writer used by every ``save`` of the package.

:func:`atomic_write` lets a callback write a temporary file
``.<name>.<host>-<pid>.<random>.tmp`` in the destination's folder and then renames it over
the destination (``os.replace``), so a reader sees either the old file or the complete new
one, never a half-written one. The temporary file is created with ``os.open(..., 0o666)``,
so the kernel applies the process umask exactly as for ``open(path, "w")``; the umask itself
is never read or changed (no ``os.umask`` call: changing it is not thread-safe).

A save that is killed (``SIGKILL``, power loss) leaves its temporary file behind; the next
save of the same destination removes it: at once when the name says it was made on this
host by a process that no longer runs, otherwise once it is older than
:data:`STALE_AFTER_S`.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import hashlib
import os
import re
import secrets
import socket
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["STALE_AFTER_S", "atomic_write", "atomic_write_text", "temp_name_pattern"]

#: Temporary files of an interrupted save older than this (seconds) are removed by the next
#: save of the same file.
STALE_AFTER_S = 3600.0


def temp_name_pattern(path) -> str:
    """The glob pattern of the temporary files :func:`atomic_write` makes for ``path``.

    Args:
        path: the destination file.

    Returns:
        ``"<folder>/.<name>.*.tmp"`` with the folder and name glob-escaped.
    """
    p = Path(path)
    return os.path.join(glob.escape(str(p.parent)), "." + glob.escape(p.name) + ".*.tmp")


_OWNER = re.compile(r"\.([0-9a-f]{8})-([0-9]+)\.[0-9a-f]+\.tmp$")


def _host_tag() -> str:
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _process_gone(pid: int) -> bool:
    if pid == os.getpid():
        return False                     # another thread of this process is saving
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except (PermissionError, OSError):
        return False                     # exists (another user's) or cannot tell
    return False


def _sweep_stale(path: Path) -> None:
    now, host = time.time(), _host_tag()
    for tmp in glob.glob(temp_name_pattern(path)):
        owner = _OWNER.search(tmp)
        with contextlib.suppress(OSError, ValueError):
            orphan = owner is not None and owner.group(1) == host and \
                _process_gone(int(owner.group(2)))
            if orphan or now - os.lstat(tmp).st_mtime > STALE_AFTER_S:
                os.unlink(tmp)


def _create_temp(path: Path) -> str:
    for _ in range(100):
        tmp = str(path.parent / f".{path.name}.{_host_tag()}-{os.getpid()}."
                                f"{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"atomic_write: could not create a temporary file next to {str(path)!r}")


def _fsync(file: str) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(file, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path, write: Callable[[str], None]) -> None:
    """Write ``path`` atomically: ``write(tmp)`` fills a temporary file, then it is renamed.

    The temporary file ``.<name>.<host>-<pid>.<random>.tmp`` (``<host>``: 8 hex digits of a
    hash of the host name) lives in the destination's folder (created
    if needed), so the final ``os.replace`` is an atomic rename on the same file system. It
    is created empty with mode ``0o666`` minus the process umask (as ``open()`` would), and
    ``write`` receives its path and must write the whole content to it (open it in
    ``"wb"``/``"w"`` mode, or pass it to ``torch.save``/``np.save`` with an open file).
    Temporary files of this destination left behind by a killed process are removed first
    (those of a process of this host that no longer runs at once, others once older than
    :data:`STALE_AFTER_S`).

    Args:
        path: the destination file (``str`` or ``os.PathLike``).
        write: a callable taking the temporary file's path (``str``) and writing to it.

    Raises:
        ValueError: ``path`` is empty.
        IsADirectoryError: ``path`` is a folder.
        OSError: writing or renaming failed; the old file (if any) is left intact and the
            temporary file removed. On a full disk (``ENOSPC``/``EDQUOT``) the message says
            ``"disk full"`` and names the file.
        Exception: whatever ``write`` raised (after the same clean-up).
    """
    if not os.fspath(path):
        raise ValueError("path is empty: give a file name")
    path = Path(os.fspath(path))
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory: give a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    _sweep_stale(path)
    tmp = _create_temp(path)
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError) and err.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", -1)):
            raise OSError(err.errno, f"disk full: could not write {str(path)!r} (the previous "
                                     f"file, if any, is unchanged; {err.strerror or err})"
                          ) from err
        raise


def atomic_write_text(path, text: str) -> None:
    """Write a text file atomically (UTF-8): :func:`atomic_write` of ``text``.

    Args:
        path: the destination file.
        text: its whole content.
    """
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
