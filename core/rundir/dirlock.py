"""A directory held by one process: an ``flock`` on ``DIR/.lock`` naming its holder.

The kernel releases an ``flock`` when its holder dies, so the lock of a killed
process is simply taken over. A link planted at the lock's name is removed,
never followed: nothing outside the directory is opened for writing.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
from pathlib import Path

from novelmap.errors import UserError

LOCK = ".lock"


def current_umask() -> int:
    # The umask can only be read by setting it; restore it at once.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class DirectoryLock:
    """``acquire`` holds ``root`` for this process or raises one ``UserError`` line;
    ``remedy`` ends that line (what the user can do about it)."""

    def __init__(self, root: Path, remedy: str) -> None:
        self.root, self.remedy = Path(root), remedy
        self._fd: int | None = None

    def acquire(self) -> None:
        path = self.root / LOCK
        if path.is_symlink():
            path.unlink()
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666 & ~current_umask())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            owner = os.read(fd, 4096).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise UserError(f"{self.root}: in use by {owner[:200]}; {self.remedy}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
            os.close(self._fd)
            self._fd = None
