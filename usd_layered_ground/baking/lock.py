"""OUT's lock: one bake per output at a time, safe against killed holders."""

from __future__ import annotations

import datetime
import errno
import fcntl
import os
import socket
import time
import warnings
from pathlib import Path

from ..errors import OutputLockedError, UsageError, WriteError
from ..output.partial import lock_path


class OutputLock:
    """OUT's lock file, OUT's name + ``.lock`` beside it, held with ``flock``.

    The kernel drops an flock when its holder dies, even by SIGKILL, so a lock
    file whose holder is gone is stale by construction: the next bake takes
    it over (with a warning naming the dead process). The file holds the
    holder's pid, host and start time, for the message a second bake shows.
    """

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        self.path = lock_path(out)
        self._fd: int | None = None

    def _open(self, flags: int) -> int:
        try:
            return os.open(self.path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise UsageError(f"the lock @{self.path}@ is a symbolic link; a bake never follows "
                                 f"one (remove it)") from None
            raise UsageError(f"cannot create the lock @{self.path}@: {exc.strerror or exc}") from None

    def _busy(self, fd: int) -> OutputLockedError:
        try:
            text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
        except OSError:
            text = ""
        owner = " ".join(text.split()) or "another process"
        return OutputLockedError(f"@{self.out}@ is being baked by another usdlayer ({owner}); wait "
                                 f"for it to finish or stop it (its lock is @{self.path}@)")

    def _flock(self, fd: int, how: int) -> None:
        """``flock(fd, how | LOCK_NB)``, waiting up to :data:`DEAD_HOLDER_GRACE` seconds when the
        lock file names a holder on this host that is no longer running: the kernel may drop a
        killed process's lock a moment after its parent saw it end (a file it passed to its
        writer process in flight, released by the kernel later). BlockingIOError when held."""
        deadline = None
        while True:
            try:
                fcntl.flock(fd, how | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                if deadline is None:
                    if not _holder_is_gone(fd):
                        raise
                    deadline = time.monotonic() + DEAD_HOLDER_GRACE
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)

    def probe(self) -> None:
        """Raise OutputLockedError when a live bake holds the lock; take nothing."""
        if not os.path.lexists(self.path):
            return
        if os.path.islink(self.path):
            raise UsageError(f"the lock @{self.path}@ is a symbolic link; a bake never follows one "
                             f"(remove it)")
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError:
            return  # gone meanwhile, or unreadable: acquire() says why
        try:
            try:
                self._flock(fd, fcntl.LOCK_SH)
            except BlockingIOError:
                raise self._busy(fd) from None
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def acquire(self) -> None:
        for _ in range(8):
            fd = self._open(os.O_RDWR | os.O_CREAT)
            try:
                self._flock(fd, fcntl.LOCK_EX)
            except BlockingIOError:
                err = self._busy(fd)
                os.close(fd)
                raise err from None
            # The previous holder unlinks the file before letting go: make sure
            # the file we locked is still the one at the path.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path, follow_symlinks=False))
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            old = os.pread(fd, 4096, 0).decode("utf-8", "replace").split()
            if len(old) >= 2 and old[0] == "pid":
                warnings.warn(f"took over the stale lock @{self.path}@ of {' '.join(old[:4])}, which "
                              f"is no longer running", stacklevel=3)
            started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
            self._fd = fd
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {started}\n".encode(), 0)
            except OSError as exc:
                self.release()
                raise WriteError(f"cannot write the lock @{self.path}@: {exc.strerror or exc}") from None
            return
        raise OutputLockedError(f"cannot take the lock @{self.path}@: other bakes keep replacing it")

    @property
    def fd(self) -> int | None:
        """The held lock's descriptor (a writer process holds a copy), or None."""
        return self._fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)  # while still holding it: see acquire()
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None


#: Seconds a bake waits for a lock whose recorded holder, on this host, has ended.
DEAD_HOLDER_GRACE = 2.0


def _holder_is_gone(fd: int) -> bool:
    """Whether the lock file open at ``fd`` names a process of this host that has ended
    (``pid N on HOST since ...``, as :meth:`OutputLock.acquire` writes it)."""
    try:
        words = os.pread(fd, 4096, 0).decode("utf-8", "replace").split()
    except OSError:
        return False
    if len(words) < 4 or words[0] != "pid" or words[2] != "on" or words[3] != socket.gethostname():
        return False
    try:
        os.kill(int(words[1]), 0)
    except ProcessLookupError:
        return True
    except (ValueError, OSError):
        return False
    return False
