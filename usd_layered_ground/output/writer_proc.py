"""The writer process: a second Python process that authors and saves a bake's
samples while the bake computes the next frames (``--writer``).

The bake makes each frame's values as numpy arrays (:class:`.writer.Writer`)
and sends them, one message a frame, over a socket pair to a process it
*spawns* (``python -m usd_layered_ground.output.writer_proc``; never forked:
forking after TBB has started is unsafe), which runs the same
:class:`.authoring.Author` the bake runs in-process otherwise, on the same
values: the two give the same file. The bake sends without waiting for
answers, until the socket's buffers (:data:`BUFFER`) are full, which bounds
its lead and its memory; the writer answers only a sync (:meth:`WriterProcess.sync`)
and its first error (a WriteError's one line: a full disk, after the rollback
to the last checkpoint), which the bake raises at its next message.

Faults. The writer runs in a session of its own and blocks SIGINT and SIGTERM:
a terminal's Ctrl-C reaches the bake's process group, and the bake alone
decides (it sends a checkpoint and waits for it, :meth:`WriterProcess.sync`). It holds a copy of OUT's lock
(its descriptor, passed over the socket), so no other bake takes the lock
before it has ended. When the bake ends (SIGKILL included) the writer sees the
socket close, or a new parent, and exits without saving anything more: the
partial file stays at its last checkpoint. When the writer dies, the bake
fails with one line (exit 1), its partial file at its last checkpoint.

Where it runs (:func:`choose`): ``--writer process`` spawns it unless this
process is daemonic (a Dask or multiprocessing worker, which may not have
children), ``sys.executable`` is no Python (a DCC's embedded one), the spawn
fails, or the writer has exited already when the bake takes OUT's lock (it
could not start); then the bake writes in-process, with the same output, and says
nothing. Re-bakes (``--edits``) and region tasks (``--region``) always write
in-process. ``inline``, the default, never spawns it: its start (0.35 s of
CPU importing USD) and the copies of every frame's arrays (pickle, socket,
unpickle) are paid back only by long bakes with a free second core
(``benchmarks/bench_writer.py``; docs/faults.md, the writer process).
"""

from __future__ import annotations

import array
import multiprocessing
import os
import pickle
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import weakref

from ..errors import WriteError

#: The ``--writer`` choices; the first is the default.
MODES = ("inline", "process")
#: Bytes of messages the socket holds for the writer (its send and receive buffers each,
#: as far as the system allows: net.core.wmem_max and rmem_max)
BUFFER = 4 << 20
_HEAD = struct.Struct("<Q")


def inline_reason(executable: str | None = None, daemonic: bool | None = None) -> str | None:
    """Why a writer process cannot be spawned from here, or None."""
    daemonic = multiprocessing.current_process().daemon if daemonic is None else daemonic
    if daemonic:
        return "this process is daemonic (a worker), which may not have children"
    exe = sys.executable if executable is None else executable
    if not exe or not re.fullmatch(r"(python|pypy)[0-9.]*(\.exe)?", os.path.basename(exe), re.IGNORECASE):
        return f"sys.executable ({exe or 'none'}) is not a Python"
    return None


def choose(mode: str) -> bool:
    """Whether a bake spawns a writer process under ``--writer mode``."""
    return mode == "process" and inline_reason() is None


def start(mode: str) -> WriterProcess | None:
    """A writer process when :func:`choose` says so and it can be spawned, else None."""
    if not choose(mode):
        return None
    try:
        return WriterProcess()
    except OSError:
        return None  # the bake writes in-process


# ----------------------------------------------------------------------
# Messages: an 8-byte length, then the pickle


def _send(sock: socket.socket, data: bytes, fds: list[int] | None = None) -> None:
    """Send a message pickled (in band: its arrays copied, as the bake goes on changing its own)."""
    head = _HEAD.pack(len(data))
    if fds:
        socket.send_fds(sock, [head], fds, socket.MSG_NOSIGNAL)
    else:
        sock.sendall(head, socket.MSG_NOSIGNAL)  # (no SIGPIPE when the writer is gone: EPIPE)
    sock.sendall(data, socket.MSG_NOSIGNAL)


def _recv(sock: socket.socket, fds: list[int] | None = None):
    """The next message, or None at the end of the stream; descriptors passed with it go to ``fds``."""
    head = _read(sock, _HEAD.size, fds)
    if head is None:
        return None
    body = _read(sock, _HEAD.unpack(head)[0], fds)
    return None if body is None else pickle.loads(body)


def _read(sock: socket.socket, n: int, fds: list[int] | None) -> bytearray | None:
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        if fds is None:
            k = sock.recv_into(view[got:])
        else:
            k, anc, _, _ = sock.recvmsg_into([view[got:]], socket.CMSG_SPACE(16))
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                    a = array.array("i")
                    a.frombytes(data[:len(data) - len(data) % a.itemsize])
                    fds.extend(a)
        if k == 0:
            return None
        got += k
    return buf


# ----------------------------------------------------------------------
# The bake's side


class WriterProcess:
    """The bake's handle on its writer process: the author's methods, sent as messages."""

    def __init__(self):
        mine, theirs = socket.socketpair()
        for sock, opt in ((mine, socket.SO_SNDBUF), (theirs, socket.SO_RCVBUF)):  # (as the system allows)
            sock.setsockopt(socket.SOL_SOCKET, opt, BUFFER)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", __name__, str(theirs.fileno())], pass_fds=[theirs.fileno()],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                start_new_session=True)  # a terminal's Ctrl-C reaches the bake's process group alone
        except BaseException:
            mine.close()
            raise
        finally:
            theirs.close()
        self.pid = self._proc.pid
        self._sock = mine
        self._error: tuple[str, bool] | None = None  #: the writer's first error, and its ``kept``
        self._halted = False
        weakref.finalize(self, _close, mine)

    # --- the author's methods --------------------------------------------------------
    def holding(self, lock_fd: int) -> WriterProcess | None:
        """Give the writer a copy of OUT's lock, held until it ends; None when it has
        ended already (it could not start: the bake writes in-process)."""
        try:
            self._post(("hold",), [lock_fd])
        except WriteError:
            self.halt()
            return None
        return self

    def open(self, partial, holes: str, uvs: bool, first: float, layers: int) -> None:
        self._post(("open", os.fspath(partial), holes, uvs, first, layers))

    def frame(self, t: float, ops: list) -> None:
        self._post(("frame", t, ops))

    def checkpoint(self, record: dict, displacement: dict, locked: dict, more: dict | None) -> None:
        self._post(("checkpoint", record, displacement, locked, more))

    def finish(self, out, compact_over: int | None) -> None:
        self._post(("finish", os.fspath(out), compact_over))
        self.sync()

    def sync(self) -> None:
        """Wait until the writer has done every message; raise its error."""
        self._post(("sync",))
        while self._error is None and self._answer() != "synced":
            pass
        self._raise()

    def halt(self) -> None:
        """End the writer, saving nothing more, and wait for it to exit."""
        if self._halted:
            return
        self._halted = True
        _close(self._sock)
        self._proc.wait()
        self._sock.close()

    # --- messages --------------------------------------------------------------------
    def _post(self, msg, fds: list[int] | None = None) -> None:
        """Send a message; it blocks while the socket's buffers are full (the writer is
        :data:`BUFFER` bytes behind), which bounds the bake's lead."""
        if self._error is None and select.select([self._sock], [], [], 0)[0]:
            self._answer()  # the writer's error, or its end
        self._raise()
        if self._halted:
            raise WriteError("the writer process has ended")
        try:
            _send(self._sock, pickle.dumps(msg, protocol=5), fds)
        except OSError:
            self._error = (self._died(), False)
            self._raise()

    def _answer(self) -> str:
        """Read the writer's next word: "synced", or its error, or its end (both kept in ``_error``)."""
        try:
            got = _recv(self._sock)
        except OSError:
            got = None
        if got is None:  # the writer is gone
            self._error = self._error or (self._died(), False)
            return "gone"
        if got[0] == "error" and self._error is None:
            self._error = got[1:]
        return got[0]

    def _raise(self) -> None:
        if self._error is not None:
            raise WriteError(self._error[0], kept=self._error[1])

    def _died(self) -> str:
        try:
            code = self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            code = None
        if code is not None and code < 0:
            how = f"signal {signal.Signals(-code).name}"
        else:
            how = f"exit code {code}" if code is not None else "its socket closed"
        return f"the writer process (pid {self.pid}) exited with {how}"


def _close(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)  # the writer reads the end
    except OSError:
        pass


# ----------------------------------------------------------------------
# The writer's side


def serve(fd: int) -> int:
    """The writer process: answer the bake's messages until its socket closes."""
    # the bake decides (module docstring): this process's own mask, held until it ends
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    parent = os.getppid()
    sock = socket.socket(fileno=fd)
    from .authoring import Author

    held: list[int] = []  # OUT's lock, kept open until this process ends
    author, error = None, None
    while True:
        msg = _recv(sock, held)
        if msg is None or os.getppid() != parent:  # the bake ended: nothing more is saved
            if author is not None and error is None:
                try:
                    author.sync()  # (the last save's commit, under way, done)
                except WriteError:
                    pass
            return 0
        kind = msg[0]
        answer = ("synced",) if kind == "sync" else None
        if kind == "sync" and error is None and author is not None:
            try:
                author.sync()  # its last save durable
            except WriteError as exc:
                error = answer = ("error", str(exc), exc.kept)
        if error is None and answer is None:
            try:
                if kind == "open":
                    if author is not None:
                        author.sync()  # (its last save's commit done first)
                    author = Author(*msg[1:])
                    author.open()
                elif kind == "frame":
                    author.frame(*msg[1:])
                elif kind == "checkpoint":
                    author.checkpoint(*msg[1:])
                elif kind == "finish":
                    author.finish(*msg[1:])
            except WriteError as exc:
                error = answer = ("error", str(exc), exc.kept)
            except Exception as exc:  # noqa: BLE001 (a bug: said on the bake's one line)
                error = answer = ("error", f"the writer process failed: {type(exc).__name__}: {exc}", False)
        if answer is not None:  # (after an error, everything but a sync is dropped)
            try:
                _send(sock, pickle.dumps(answer, protocol=5))
            except OSError:
                return 0


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1])))
