"""Local Dask workers forked from a warm server: how the CLI starts ``--workers``'s processes.

A local cluster's worker processes are spawned by default, each a fresh Python
that imports distributed and then the bake's modules (USD, SciPy, the kernels):
two seconds of CPU each, paid by every worker before its first region task, on
the cores the client needs too. :func:`forked_workers` starts multiprocessing's
fork server first instead, as the command begins, with those modules
preloaded and the workers' environment (:data:`..regions.dask.WORKER_ENV`,
which USD reads as it loads); the cluster's workers are then forks of it: the
imports are paid once, while the client reads the input and plans, and a
worker is ready as soon as it is forked, and gone as soon as it is closed.

The fork server is process-wide (multiprocessing keeps one a process, and
dask's setting of the start method is global), so the CLI owns it, as it
owns signal handlers: started here for one bake, used by it alone (dask's
configuration set for the call and restored after) and ended after it. It
starts with SIGINT and SIGTERM ignored, which its forks keep (a Ctrl-C then
reaches the client alone, as with spawned workers). Where it cannot be had
(no fork server on this system, one running already, its start failing) the
workers are spawned as the library starts them: the same bake, slower to start.
"""

from __future__ import annotations

import contextlib
import os
import signal
from typing import Callable, ContextManager, Iterator

#: The modules the fork server imports before it forks any worker: Dask's worker,
#: and everything a region task runs (:func:`..regions.dask._bake_region`).
PRELOAD = ("distributed", "usd_layered_ground.baking.baker", "usd_layered_ground.regions.dask",
           "usd_layered_ground.regions.kept")


def _server():
    """multiprocessing's fork server of this process when it can be started here, else None."""
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return None
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    if server is None or not hasattr(server, "_stop") or getattr(server, "_forkserver_pid", 0) is not None:
        return None  # (another version of multiprocessing, or one running already: not ours to stop)
    return server


@contextlib.contextmanager
def forked_workers(env: dict[str, str], starting: Callable[[], ContextManager] | None = None) -> Iterator[bool]:
    """While the block runs, a local Dask cluster's workers are forks of a server that
    has imported :data:`PRELOAD` in ``env`` (added to this process's environment);
    yields whether they are (False: spawned, as without it). ``starting``: the context
    the server starts in (the CLI's, that ignores SIGINT and SIGTERM)."""
    server = _server()
    if server is None:
        yield False
        return
    import multiprocessing

    import dask

    multiprocessing.get_context("forkserver").set_forkserver_preload(list(PRELOAD))
    saved = {k: os.environ.get(k) for k in env}
    try:
        os.environ.update(env)  # (the server's environment, inherited as it starts, no longer)
        with starting() if starting is not None else contextlib.nullcontext():
            server.ensure_running()
    except OSError:
        yield False
        return
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    try:
        with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
            yield True
    finally:
        # Its forks, the workers, are the cluster's, closed by then. Told to stop, it would tear
        # its interpreter down (0.3 s of USD and SciPy's modules) while this command waits on it:
        # it has nothing to save, so it is killed, by its pid (a child of this process), and reaped.
        with contextlib.suppress(OSError, TypeError):
            os.kill(server._forkserver_pid, signal.SIGKILL)
        server._stop()
