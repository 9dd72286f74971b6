"""Region bakes on a Dask cluster: every region of a split as one task, then the merge.

:func:`bake_on_dask` starts a local cluster (``workers`` processes, one
thread each) or joins the one at ``scheduler``, checks that the workers see
OUT's folder (their region files go beside OUT, so a remote cluster needs a
shared filesystem), runs region k of n for every k, each retried by Dask when
its worker is lost (a retried region resumes its own partial file), and
merges them into OUT (:func:`merge_with_report`: the region files, and their
reports when a report is asked for). A task runs the library's bake alone: no
signal handler, no child process of its own.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import secrets
import signal
import threading
import time
import warnings
from concurrent.futures import CancelledError
from pathlib import Path
from typing import TYPE_CHECKING, Callable, ContextManager

if TYPE_CHECKING:  # (imported where a bake runs: a merge needs none of the bake's kernels)
    from ..baking.baker import BakeRequest

from ..baking.plan import region_colliders, region_path
from ..baking.report import (
    ReportResumedError,
    merge_reports,
    region_report_path,
    write_json,
    write_region_report,
)
from ..errors import BakeError, Interrupted, LayeredGroundError, UsageError, check_replaceable
from ..words import count
from .merge import merge, missing_regions

#: Times Dask runs a region task again after its worker is lost.
RETRIES = 3
#: Times a region task the scheduler cancelled ("already forgotten") is submitted again.
RESUBMITS = 3
#: Seconds between a region task's looks for the stop file of a :class:`StopRequest`.
STOP_POLL_S = 0.2
#: The environment of a local cluster's worker processes (see :func:`bake_on_dask`).
WORKER_ENV = {"PXR_WORK_THREAD_LIMIT": "1", "TF_ENV_SETTING_ALERTS_ENABLED": "0"}  # (no banner for it)


def _sees(path: str, token: str) -> bool:
    """On a worker: whether it reads ``token`` in ``path``."""
    try:
        return Path(path).read_text() == token
    except OSError:
        return False


class StopRequest:
    """A stop asked of a running Dask bake, as of a :class:`..baking.baker.Baker` (``running``,
    ``stop_requested``, ``request_stop``, safe from a signal handler): every region task stops
    after its current frame, saving a checkpoint, and tasks not started do not start. It
    reaches the workers as a file beside OUT (they see OUT's folder: checked first), which
    each task looks for between frames."""

    def __init__(self):
        self.running = False  #: True while region tasks run
        self.path: Path | None = None  #: the stop file, once the bake names it
        self._stop: int | None = None

    @property
    def stop_requested(self) -> int | None:
        return self._stop

    def request_stop(self, signum: int = signal.SIGTERM) -> None:
        self._stop = signum
        if self.path is not None:
            try:
                self.path.write_text(str(signum))
            except OSError:
                pass  # (a second signal still stops at once)


def _stopper(path: str | None, baker) -> Callable[[int, int, float], None]:
    """On a worker: a progress callback that asks ``baker`` to stop once ``path`` exists
    (looked for at most five times a second)."""
    last = [0.0]

    def progress(done: int, total: int, t: float) -> None:
        now = time.monotonic()
        if path is None or now - last[0] < STOP_POLL_S:
            return
        last[0] = now
        if os.path.exists(path) and baker.stop_requested is None:
            baker.request_stop(_signum(path))
    return progress


def _signum(path: str) -> int:
    try:
        return int(Path(path).read_text())
    except (OSError, ValueError):
        return int(signal.SIGTERM)


def _bake_region(fields: dict, k: int, n: int, plan=None, stop: str | None = None) -> dict:
    """On a worker: bake region k of n; a small summary (a report holds open files), with
    the warnings the bake gave, for the client to give in its own words (a worker's
    own stderr would print them raw, once per worker). A region file this very task
    finished already is kept (:mod:`.kept`). ``stop``: the stop file of
    :class:`StopRequest`."""
    if stop is not None and os.path.exists(stop):
        return {"k": k, "stopped": _signum(stop)}  # (a value, not an error: Dask would retry it)
    fields = dict(fields, output=str(region_path(fields["output"], k, n)), region=(k, n), overwrite=True)
    steps, t, cpu = {}, time.perf_counter(), time.thread_time()  # the task's steps, s (``seconds`` of bake_on_dask)

    def step(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        steps[name], t = now - t, now

    with warnings.catch_warnings(record=True) as caught:  # (a task's thread; one per worker here)
        warnings.simplefilter("always")
        from ..baking.baker import Baker, BakeRequest
        from .kept import finished_region

        step("import")
        baker = Baker(BakeRequest(**fields), plan)
        step("read")
        kept = finished_region(baker)
        if kept is not None:
            totals = kept.get("totals", {})
            return {"k": k, "frames": totals.get("frames", 0), "colliders": kept.get("colliders", []),
                    "carved_faces": totals.get("carved_faces", 0), "samples": totals.get("samples_written", 0),
                    "warnings": [], "kept": True, "seconds": steps}
        try:
            report = baker.run(_stopper(stop, baker))
        except Interrupted as exc:  # its checkpoint saved
            return {"k": k, "stopped": exc.signum}
        step("bake")
    write_region_report(baker, report)
    step("report")
    steps["cpu"] = time.thread_time() - cpu  # (the task's thread: its worker's one)
    before = report.earlier or {}  # a resumed region: the frames before its resume too
    return {"k": k, "frames": len(report.frames), "colliders": report.colliders,
            "carved_faces": report.carved_faces + before.get("carved_faces", 0), "samples": report.samples_written,
            "warnings": [str(w.message) for w in caught], "seconds": dict(steps, **{
                f"bake.{key}": v for key, v in report.seconds.items()})}


class _Held:
    """The warnings of region tasks, given in region order (regions 1, 2, ...) as the regions
    end, once each however many regions gave it (``warned``: the lines given already)."""

    def __init__(self, warned: set[str]):
        self.warned, self.by_region, self.next = warned, {}, 1

    def add(self, k: int, lines: list[str]) -> None:
        self.by_region[k] = lines
        while self.next in self.by_region:
            self._give(self.by_region.pop(self.next))
            self.next += 1

    def give_all(self) -> None:
        for k in sorted(self.by_region):
            self._give(self.by_region.pop(k))

    def _give(self, lines: list[str]) -> None:
        for line in lines:
            if line not in self.warned:
                self.warned.add(line)
                warnings.warn(line, stacklevel=4)


def _warm() -> None:
    """On a worker: import the bake's modules (half a second of USD, SciPy and the kernels),
    while the client still plans, rather than in the first region task."""
    import importlib

    importlib.import_module("usd_layered_ground.baking.baker")


def _plan_into(planned: dict, bake_input, n: int) -> None:
    """In a thread of the client: the n-region split of ``bake_input`` (or the error) into ``planned``."""
    try:
        planned["plan"] = region_colliders(bake_input, bake_input.params, 1, n)[0]
    except BaseException as exc:  # noqa: BLE001 (raised again by the client's own thread)
        planned["error"] = exc


def _check_splittable(request: BakeRequest, how: str):
    """Read the input here, before any cluster starts: its errors, and a bake that does
    not split (refinement), are one line now rather than a traceback on every worker."""
    from ..params.check import where
    from ..shot.read import read_input

    got = read_input(request.input, request.params, ground=request.ground, colliders=request.colliders,
                     frames=request.frames, stage_params=request.stage_params,
                     purpose=request.collider_purpose, frames_outside=request.frames_outside)
    p = got.params
    if p.refine > 1:
        raise UsageError(f"{how}: a refined bake bakes whole, in one process ({where(p.origin.get('refine', 'default'), 'refine')} "
                         f"= {p.refine}); bake without --workers and --scheduler, or with --refine 1")
    return got


def bake_on_dask(request: BakeRequest, n: int, *, workers: int | None = None, scheduler: str | None = None,
                 say: Callable[[str], None] = lambda line: None, report: str | None = None,
                 seconds: dict | None = None, starting: Callable[[], ContextManager] | None = None,
                 stop: StopRequest | None = None) -> list[dict]:
    """Bake ``request`` as ``n`` region tasks on Dask and merge them into its output
    (and their reports into ``report``, a JSON file, when given). ``seconds``, a dict,
    gets the time each phase took: ``cluster`` (starting it and checking the
    workers), ``regions`` (the region tasks), ``merge``, and ``steps`` those of the
    start (``import``, ``read``, ``start``, ``warm``, ``probe``, ``plan``), each region task's
    own (``region K``: ``import``, ``read``, ``bake``, ``report``, its thread's ``cpu``, and its
    bake's phases) and
    the cluster's ``close after the merge``. ``starting``: a context manager
    the local cluster's worker processes start in (the CLI's: they start with SIGINT and
    SIGTERM ignored, so that a Ctrl-C to the terminal reaches the client alone, which
    stops the cluster; the library itself touches no signal). ``stop``: a :class:`StopRequest`
    that the caller may fire while the region tasks run (the CLI's first SIGINT or SIGTERM):
    they stop after their current frame with a checkpoint, and Interrupted is raised once
    every running one has; region files finished by then are kept for the next run."""
    seconds = {} if seconds is None else seconds
    started = lap = time.perf_counter()

    def step(name: str) -> None:  # the client's steps, each into seconds["steps"]
        nonlocal lap
        now = time.perf_counter()
        steps[name], lap = now - lap, now

    steps = seconds.setdefault("steps", {})
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:  # pragma: no cover - a dependency of the package
        raise UsageError("--workers and --scheduler need dask.distributed (pip install 'dask[distributed]')") from None
    step("import")
    out = Path(request.output)
    check_replaceable(out, overwrite=request.overwrite)
    # The read's warnings are given here, and kept: the region tasks read the input again and
    # give them again, which the client then leaves out (once each, wherever it came from).
    with warnings.catch_warnings(record=True) as read:
        warnings.simplefilter("always")
        got = _check_splittable(request, "--scheduler" if scheduler else f"--workers {workers or 1}")
    step("read")
    warned = {str(w.message) for w in read}
    for w in read:
        warnings.warn(str(w.message), w.category, stacklevel=2)
    g = got.grid
    where = scheduler or f"a local Dask cluster of {count(workers or 1, 'worker')}"
    say(f"usdlayer: ground <{got.scene.ground.path}>: {g.nu} x {g.nv} faces of {g.du:.4g} x {g.dv:.4g}, "
        f"{count(g.layers, 'layer')} {g.spacing:.4g} apart; {count(len(got.colliders), 'collider')}; frames "
        f"{got.frames[0]:g}:{got.frames[-1]:g}; {count(n, 'region')} on {where}")
    fields = {f.name: getattr(request, f.name) for f in dataclasses.fields(request)}
    # The split, made once here while the cluster starts (its workers' start is mostly waiting),
    # not by every region task: each would pose every collider at every frame and half-frame.
    planned: dict = {}
    planning = threading.Thread(target=_plan_into, args=(planned, got, n), name="usdlayer-plan")
    planning.start()
    cluster = None
    if scheduler is None:
        # One task a worker, one worker a core: USD's own threads would only contend, and
        # its parallel composition, run from a worker's task thread, was seen to spin
        # without end (a TBB wait inside Pcp's parallel indexer). Each worker's USD runs
        # single-threaded: the environment of the processes this cluster starts, no more.
        # (silence_logs: the cluster's own log level, WARNING unless told; its warnings, such as a
        # worker killed on a stop, are the cluster's business, and any failure is raised here)
        with starting() if starting is not None else contextlib.nullcontext():
            cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1, processes=True,
                                   dashboard_address=None, env=dict(WORKER_ENV), silence_logs=logging.ERROR)
        step("start")
    try:
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout="20s")
        except (OSError, ValueError, TypeError) as exc:
            raise UsageError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc}); "
                             f"give its address as tcp://host:8786") from None
        with client:
            client.run(_warm)  # (every worker at once, while the plan's thread runs here)
            step("warm")
            token = secrets.token_hex(8)
            probe = out.parent / f".{out.name}.probe-{token}"
            probe.write_text(token)
            try:
                if not client.submit(_sees, str(probe.resolve()), token, pure=False).result():
                    raise UsageError(f"the Dask workers at {scheduler or 'the local cluster'} cannot read "
                                     f"@{out.parent.resolve()}@: region files go beside OUT, so the "
                                     f"workers need it on a shared filesystem")
            finally:
                probe.unlink(missing_ok=True)
            step("probe")
            planning.join()
            if "error" in planned:
                raise planned["error"]
            step("plan")
            t0 = time.perf_counter()
            seconds["cluster"] = t0 - started
            split = client.scatter(planned["plan"], broadcast=True)
            stop = stop if stop is not None else StopRequest()
            stop.path = out.parent.resolve() / f".{out.name}.stop-{token}"
            def submit(k: int):
                return client.submit(_bake_region, fields, k, n, split, str(stop.path), retries=RETRIES,
                                     pure=False)

            futures = {submit(k): k for k in range(1, n + 1)}
            resubmitted = dict.fromkeys(range(1, n + 1), 0)
            done = []
            stop.running = True
            # The regions' warnings are given in region order, whichever task ends first: a region's
            # are held until every region before it has ended (all of them given on a failure or stop).
            held = _Held(warned)
            try:
                pending = as_completed(list(futures))
                for fut in pending:
                    try:
                        result = fut.result()
                    except LayeredGroundError:
                        raise  # the region's own one-line error
                    except CancelledError:
                        # The scheduler forgot the task ("already forgotten"), or cancelled it with the
                        # scattered plan when it restarted a worker that stopped answering (both seen in
                        # full runs of the suite, with a cluster at --scheduler): a region task is
                        # idempotent (its region file resumes), so it goes again, with the plan scattered
                        # anew if it was lost, at most RESUBMITS times.
                        k = futures[fut]
                        if resubmitted[k] >= RESUBMITS or stop.stop_requested is not None:
                            raise BakeError(f"region {k}'s task was cancelled on Dask "
                                            f"{count(resubmitted[k] + 1, 'time')}; its partial file is kept: "
                                            f"bake again to resume it") from None
                        resubmitted[k] += 1
                        if split.status != "finished":  # the plan went with a restarted worker
                            split = client.scatter(planned["plan"], broadcast=True, hash=False)  # (a key of its own)
                        again = submit(k)
                        futures[again] = k
                        pending.add(again)
                        continue
                    except Exception as exc:  # the cluster's: a worker lost past its retries, ...
                        raise BakeError(f"a region task failed on Dask ({type(exc).__name__}: "
                                        f"{' '.join(str(exc).split())}); its partial file is kept: "
                                        f"bake again to resume it") from None
                    held.add(result["k"], result.pop("warnings", []))
                    steps[f"region {result['k']}"] = result.pop("seconds", {})
                    if "stopped" in result:
                        continue  # by the stop request: its checkpoint saved, or not begun
                    done.append(result)
                    frames = sum(d["frames"] for d in done if not d.get("kept"))
                    rate = frames / max(time.perf_counter() - t0, 1e-9)
                    say(f"usdlayer: progress: region {result['k']} "
                        f"{'kept (baked already)' if result.get('kept') else 'done'}, "
                        f"{len(done)}/{count(n, 'region')}, {rate:.1f} frames/s overall")
            finally:
                held.give_all()
            stop.running = False
            if stop.stop_requested is not None:
                raise Interrupted(f"stopped by {signal.Signals(stop.stop_requested).name} with "
                                  f"{len(done)} of {count(n, 'region')} finished", signum=stop.stop_requested)
            seconds["regions"] = time.perf_counter() - t0
    except BaseException as exc:
        planning.join()
        if cluster is not None:
            cluster.close()
        if isinstance(exc, Interrupted):  # (whether any region task had been given out)
            exc.regions_began = stop is not None and stop.path is not None
        raise
    finally:
        if stop is not None and stop.path is not None:
            stop.running = False
            stop.path.unlink(missing_ok=True)
    # A local cluster's workers take a second or so to stop: they stop while the merge runs.
    closing = threading.Thread(target=cluster.close, name="usdlayer-cluster-close") if cluster else None
    if closing is not None:
        closing.start()
    t2 = time.perf_counter()
    try:
        merge_with_report(out, n, overwrite=True, report=report, keep=False)
        seconds["merge"] = time.perf_counter() - t2
    finally:
        if closing is not None:
            closing.join()
            steps["close after the merge"] = time.perf_counter() - t2 - seconds.get("merge", 0.0)
    return sorted(done, key=lambda d: d["k"])


def merge_with_report(out: str | os.PathLike, n: int | None, *, overwrite: bool, report: str | None,
                      keep: bool) -> list[Path]:
    """Merge the region files beside ``out`` (:func:`..baking.plan.merge`) and, when
    ``report`` is given, their reports into it; the reports are checked first,
    so a refused one writes nothing. Removes the region files and their reports
    unless ``keep``; returns the region files."""
    from .files import region_count

    check_replaceable(out, overwrite=overwrite)  # before the reports: a directory at once
    merged = refused = None
    if report is not None:
        regions_n = n if n is not None else region_count(Path(out))
        missing_regions(out, regions_n)  # a missing region is said as such, not as its missing report
        try:
            merged = merge_reports([region_report_path(region_path(out, k, regions_n))
                                    for k in range(1, regions_n + 1)], str(out))
        except ReportResumedError as exc:  # OUT is whole all the same: merged, and the report refused after
            refused = exc
    used = merge(out, n, overwrite=overwrite)
    if refused is not None:
        raise UsageError(f"wrote @{out}@, but not the report @{report}@: {refused}")
    if report is not None:
        write_json(report, merged)
    if not keep:
        for p in used:
            p.unlink(missing_ok=True)
            region_report_path(p).unlink(missing_ok=True)
    return used


def default_regions(workers: int | None) -> int:
    """Regions of a split: one per worker of a local cluster (``workers``: its workers are this
    machine's cores, alike, and every region costs its own read, region file and share of the
    merge: on W9 with 2 workers, 4 regions took 3 s more CPU than 2, the merge 0.6 s more);
    with a cluster of its own (``workers`` None), twice the client's cores, so a slow worker
    does not hold the rest."""
    return max(1, workers) if workers else max(1, 2 * (os.cpu_count() or 1))
