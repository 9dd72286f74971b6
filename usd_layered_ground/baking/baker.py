"""The bake: read the input, then for each frame pose, step and write.

:class:`Baker` reads the input (:func:`..shot.read.read_input`), checks the
output and the memory budget, and samples the rest surface. :meth:`Baker.run`
takes OUT's lock (:mod:`.lock`) and loops over the frames: it poses
every collider at the frame and its sub-steps (:mod:`..shot.colliders`),
changes the ground state with :func:`..core.step.step`, and hands the tiles
that changed to the writer (:mod:`..output.writer`). :mod:`.checkpoint`
saves checkpoints, resumes, and cleans up after a failure; a stop request
(:meth:`Baker.request_stop`, or a ``stop`` event given to :meth:`Baker.run`)
ends the bake after the current frame with a checkpoint. The bake installs no
signal handler: the CLI does.

:class:`BakeRequest` declares the bake's options once: its fields marked
:data:`KEYWORD` are the keywords of :func:`usd_layered_ground.bake` and
:func:`usd_layered_ground.request` (:data:`KEYWORDS`), with their types,
defaults and one line of documentation each.

:class:`Baker` is internal: the package's top level offers it for one release
more, as a deprecation (see docs/api.md).
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

from ..core import collision, outline, settle
from ..core.accumulate import Accumulation
from ..core.contact import contact_displacement
from ..core.grid import Grid, face_centre_heights
from ..core.outline import Outline
from ..core.rule_params import RuleParams
from ..core.state import POINTS, GroundState
from ..core.step import ColliderMotion, same_pose, step, substep_times, velocity
from ..errors import ColliderFrameError, Interrupted, UsageError
from ..output import writer_proc
from ..output.writer import Writer
from ..params import ParamSources
from ..params.keyed import Keyed, at_time
from ..shot.collider_rules import record_text
from ..shot.colliders import ColliderGprim
from ..shot.read import BakeInput, read_input
from ..shot.rest import RestSurface
from ..usd.contract import COLLIDER_RULES, SOFTNESS
from ..usd.stage_files import composed_files
from . import plan as region_plan
from .checkpoint import RunState, Session
from .lock import OutputLock
from .memory import check_memory
from .output_checks import check_not_composed, check_output
from .report import BakeReport
from .spool import FrameReport
from .with_edits import Rebake


def keyword(default: Any, doc: str) -> Any:
    """A field of :class:`BakeRequest` that is a keyword of the Python API,
    with its one line of documentation (``help(usd_layered_ground.bake)``)."""
    return field(default=default, metadata={"keyword": doc})


@dataclass
class BakeRequest:
    """What to bake: the files, the parameter sources and the options.

    The fields made with :func:`keyword` are the bake's options, declared here
    once: :func:`usd_layered_ground.bake` and :func:`usd_layered_ground.request`
    take them as keywords (:data:`KEYWORDS`), and the command line's flags of
    the same names fill them in. ``params``, ``stage_params`` and ``region``
    are set by the command line and the region bakes, not by a keyword.
    """

    input: str
    output: str
    #: parameter sources around the input's own authored values (ranked as docs/parameters.md says)
    params: ParamSources = field(default_factory=ParamSources)
    #: read the ground prim's ``layeredGround:*`` attributes (False: ``params`` alone)
    stage_params: bool = True
    ground: str | None = keyword(
        None, "as --ground: the ground prim's path (None: the one the stage names, or its only "
              "one)")
    colliders: list[str] | None = keyword(
        None, "as --collider repeated: the colliders' prim paths (None: every one the stage has)")
    frames: tuple[float, float] | None = keyword(
        None, "as --frames A:B: (first, last), both included, or 'A:B' (None: the stage's range)")
    frames_outside: bool = keyword(
        False, "as --frames-outside: bake ``frames`` even wholly outside the stage's time range")
    overwrite: bool = keyword(False, "as --overwrite: replace an existing OUT")
    resume: bool = keyword(
        False, "as --resume: continue the partial file from its last checkpoint (a matching one is "
               "continued anyway; this makes it explicit, and warns when there is none)")
    restart: bool = keyword(
        False, "as --restart: discard a partial file and bake from the first frame")
    skip_bad_frames: bool = keyword(
        False, "as --skip-bad-frames: ignore a collider at the frames where its data is unusable")
    collider_purpose: str = keyword(
        "proxy-if-present", "as --collider-purpose: 'proxy-if-present' (a model's proxy gprims "
                            "collide when it has any, else its render ones) or 'render'")
    #: (k, n): bake region k of an n-region split into ``output``, a region
    #: file (:mod:`.plan`); None bakes the whole ground
    region: tuple[int, int] | None = None
    #: lay out only the tiles a collider reaches, the rest cover over the others (contract
    #: v7); False: every tile in full, as before v7 (the layout the tests compare it with)
    sparse: bool = True
    edits: str | None = keyword(
        None, "as --edits: re-bake the existing OUT with this edits layer over it, from its first "
              "edited frame (README, Editing a frame and re-baking); OUT is replaced without "
              "``overwrite``")
    writer: str = keyword(
        "inline", "as --writer: 'inline' (this process authors and saves) or 'process' (a writer "
                  "process beside it, where one can be spawned; the same output)")


#: The bake's options that are keywords of the Python API, in their order, with their docs.
KEYWORDS: dict[str, str] = {f.name: f.metadata["keyword"] for f in dataclasses.fields(BakeRequest)
                            if "keyword" in f.metadata}

#: ``progress(frames_done, frames_total, timecode)``, called after every frame.
ProgressFn = Callable[[int, int, float], None]


class Baker:
    """Holds everything a bake needs once the input is read and checked.

    Building one reads the input, checks OUT (and, for a re-bake, the edits)
    and the memory budget, and samples the rest surface; :meth:`run` bakes.
    ``plan`` is a region's split, made already (a Dask bake's tasks share it);
    without it a region bake makes its own.
    """

    def __init__(self, request: BakeRequest, plan: region_plan.Plan | None = None):
        if request.writer not in writer_proc.MODES:
            raise UsageError(f"writer {request.writer!r} is none of {', '.join(writer_proc.MODES)}")
        # Spawned first, so that its import of USD overlaps the reading of the input (re-bakes
        # and region tasks write in-process); it waits for run(), and ends with this Baker if
        # never run.
        self._proc = None if request.edits or request.region else writer_proc.start(request.writer)
        check_output(request.output, input=request.input,
                     overwrite=request.overwrite or request.edits is not None)
        self.request = request
        self.input: BakeInput = read_input(request.input, request.params, ground=request.ground,
                                           colliders=request.colliders, frames=request.frames,
                                           stage_params=request.stage_params,
                                           purpose=request.collider_purpose,
                                           frames_outside=request.frames_outside)
        self.scene, self.frames, self.grid = self.input.scene, self.input.frames, self.input.grid
        check_not_composed(request.output, input=request.input,
                           composed=composed_files(self.scene.stage))
        #: the parameters used, auto values resolved: the output records these
        self.params = self.input.params
        #: the merged parameters, auto values still auto
        self.merged = self.input.merged
        self.colliders: list[ColliderGprim] = self.input.colliders

        self.rebake: Rebake | None = None
        if request.edits is not None:  # read and checked before anything is written
            if request.region is not None:
                raise UsageError("--edits re-bakes a whole bake; it does not go with --region")
            self.rebake = Rebake(request.edits, request.output, self.input, restart=request.restart)

        self.region_record: dict | None = None
        #: the window of the ground the state covers: the whole, a large ground's reach, a region's
        self.window: Grid = self.grid
        #: (tiles_v, tiles_u) bool — the tiles the layout holds in full (the rest cover holds
        #: the others: contract v7), or None: every tile
        self.reached = None
        if request.region is not None:
            self._restrict_to_region(*request.region, plan)
            self.reached = self.plan.reached(self.grid)
        elif self.rebake is None:  # (an edit may change any tile)
            whole = region_plan.whole_plan(self.input, self.params)
            self.window = region_plan.reach_window(self.input, whole)
            self.reached = None if whole is None or not request.sparse else whole.reached(self.grid)
        else:  # OUT's layout: the re-bake continues OUT
            self.reached = self.rebake.reached
        check_memory(self.grid, self.params.save_mib, window=self.window, region=request.region)
        # The kernels' distance transforms and dilations (SciPy's ndimage, 0.3 s to import) are
        # imported on first use; a bake imports them here, once the input is read and checked, so
        # that a bad input fails fast and no frame's time holds the import.
        from scipy import ndimage  # noqa: F401

        g = self.grid
        self.rest = RestSurface(self.scene.ground, g)
        rest, normals = self.rest.window(self.window)
        self.state = GroundState(self.window, rest, normals)
        if self.params.outline == "contour":  # hole edges on the colliders' contours (core.outline)
            self.state.outline = Outline(self.window)
        self.face_heights = face_centre_heights(rest)
        #: the top of the layer volume: a deforming collider's points below it are in the ground
        self.ceiling = self.rest.maximum() + 0.5 * g.spacing
        #: frames per second: settling's steps fall at shot times
        self.fps = float(self.scene.stage.GetTimeCodesPerSecond())

    def _rules_at(self, fi: int) -> RuleParams:
        """The rules' parameters at frame ``fi``, keyed ones resolved there."""
        return RuleParams.from_params(at_time(self.params, self.frames[fi]), self.grid)

    def _own_rules(self, motions: list[ColliderMotion], fi: int, rp: RuleParams, own: dict, keyed: bool) -> None:
        """Give the motion of each collider in ``own`` its own rule parameters at frame ``fi``
        (None where they are the ground's, ``rp``) and whether they changed since the frame
        before (a keyed one: the collider is then not still). Where neither the ground's
        (``keyed``) nor the collider's are keyed, they are made once for the bake."""
        t = self.frames[fi]
        ground = None
        for m in motions:
            rules = own.get(m.posed.name)
            if rules is None:
                continue
            fixed = not keyed and not rules.keyed
            if fixed and m.posed.name in self._fixed_rules:
                m.rules = self._fixed_rules[m.posed.name]
                continue
            if ground is None:
                ground = at_time(self.params, t)
            mine = RuleParams.from_params(rules.over(ground, t), self.grid)
            m.rules = None if mine.same_as(rp) else mine
            if fixed:
                self._fixed_rules[m.posed.name] = m.rules
            elif fi and rules.keyed:
                t0 = self.frames[fi - 1]
                m.rules_changed = not mine.same_as(
                    RuleParams.from_params(rules.over(at_time(self.params, t0), t0), self.grid))

    def _restrict_to_region(self, k: int, n: int, plan: region_plan.Plan | None) -> None:
        """Keep the colliders of region k of the n-region split (:func:`.plan.plan`)."""
        #: every collider, in order, for the merged report
        self.collider_order = [c.path for c in self.input.colliders]
        self.plan, self.colliders = region_plan.region_colliders(self.input, self.params, k, n,
                                                                 plan)
        self.input = dataclasses.replace(self.input, colliders=self.colliders)
        self.window = self.plan.window(self.grid, k)
        self.region_record = {"k": k, "n": n, "plan": self.plan.fingerprint}

    # ------------------------------------------------------------------
    # Stopping

    @property
    def running(self) -> bool:
        """True while :meth:`run` is between taking and releasing OUT's lock."""
        return self._running

    def request_stop(self, signum: int = signal.SIGTERM) -> None:
        """Ask a running bake to stop after its current frame, saving a checkpoint.

        Safe to call from a signal handler; :meth:`run` then raises
        :class:`Interrupted` (exit 128 + ``signum``).
        """
        self._stop = signum

    @property
    def stop_requested(self) -> int | None:
        """The signal number of a pending stop request, or None."""
        return self._stop

    _running = False
    _stop: int | None = None

    def run(self, progress: ProgressFn | None = None,
            stop: threading.Event | None = None) -> BakeReport:
        """Bake every frame into the partial file, then move it onto OUT.

        A partial file that an interrupted run of this same bake left is
        continued from its last checkpoint (:meth:`.checkpoint.Session.start`);
        ``request.restart`` discards it instead, and one of another bake is refused.

        progress : called as ``progress(frames_done, frames_total, timecode)`` after each frame.
        stop : an event (anything with ``is_set()``) another thread may set: the bake then
            stops after its current frame as on :meth:`request_stop` (SIGTERM).
        """
        lock = OutputLock(self.request.output)
        self._running = True
        try:
            lock.acquire()
            try:
                # OUT may have appeared meanwhile
                check_output(self.request.output, input=self.request.input,
                             overwrite=self.request.overwrite or self.rebake is not None,
                             probe_lock=False)
                return self._run_locked(progress, stop, self._writer_process(lock))
            finally:
                lock.release()
        finally:
            self._running = False

    def _writer_process(self, lock: OutputLock) -> writer_proc.WriterProcess | None:
        """A writer process holding OUT's lock, or None: this process writes (re-bakes and
        regions do)."""
        proc, self._proc = self._proc, None  # (a second run of this Baker writes in-process)
        return proc and proc.holding(lock.fd)

    def _stop_signal(self, stop: threading.Event | None) -> int | None:
        """The signal number of a stop asked by :meth:`request_stop` or the ``stop`` event."""
        if self._stop is None and stop is not None and stop.is_set():
            return int(signal.SIGTERM)
        return self._stop

    def _run_locked(self, progress: ProgressFn | None, stop: threading.Event | None,
                    proc: writer_proc.WriterProcess | None = None) -> BakeReport:
        """The frame loop, OUT's lock held: start or resume the session, then pose, step,
        write and checkpoint each frame; finish the file, or clean up after a failure."""
        g, state = self.grid, self.state
        report = BakeReport(self.request.output, g, colliders=[c.path for c in self.colliders],
                            meters_per_unit=self.scene.meters_per_unit)
        writer = Writer(self.request.output, self.scene, g, state, self.params, self.frames,
                        surface=self.rest,
                        uvs=False if self.region_record else None,  # a region's UVs: the merge's
                        reached=self.reached, proc=proc)
        writer.art = self.input.art_directed
        if self.input.collider_rules:  # (every collider's, a region's too: the merge keeps region 1's)
            writer.extra_metadata[COLLIDER_RULES] = record_text(self.input.collider_rules)
        if self.input.softness is not None:  # what painted it: --edits and --resume check it
            writer.extra_metadata[SOFTNESS] = self.input.softness.digest
        session = Session(self.input, state, writer, output=self.request.output,
                          skip_bad_frames=self.request.skip_bad_frames)
        if self.region_record is not None:
            writer.extra_metadata["region"] = region_plan.record(self.region_record, session)
            session.settings["region"] = self.region_record

        run = session.run
        keyed = any(isinstance(v, Keyed) for v in vars(self.params).values())
        rp = self._rules_at(0)
        #: the colliders with rule parameters of their own (docs/parameters.md), by path
        own = {src.path: src.rules for src in self.colliders if src.rules is not None}
        self._fixed_rules: dict = {}  #: the unkeyed ones, by path, made once (:meth:`_own_rules`)
        voxel = g.face_area * g.spacing  # the volume of one face of one layer
        #: fresh matter (accumulationRate), None when off: its amounts fall at shot times
        accrued = Accumulation.of(self.params.accumulation_rate, self.fps)
        rebake = self.rebake
        try:
            if rebake is not None:
                rebake.start(session)
                report.edits = rebake.edits
            else:
                report.warnings = session.start(self.request.resume, self.request.restart)
            report.resumed_at = run.saved_from = run.next
            if rebake is None and run.next:
                restored = ("carved_faces", "carved_volume", "refilled_volume", "settled_volume",
                            "accumulated_volume")
                report.earlier = {"frames": run.next, "displaced_volume": run.displaced,
                                  **{k: getattr(run, k) for k in restored}}
            #: a re-bake computes frames before its edit again, unwritten, when OUT lacks its state
            first = rebake.first if rebake is not None else 0
            if rebake is not None:  # (run.next is later when it continues a stopped re-bake)
                report.resumed_at = max(run.next, min(first + 1, len(self.frames)))

            for fi in range(run.next, len(self.frames)):
                signum = self._stop_signal(stop)
                if signum is not None:  # a stop request: save what is done, then stop
                    if run.next > run.saved:
                        session.checkpoint(report.warnings)
                    writer.sync()  # (a writer process's save done)
                    raise Interrupted("", signum=signum)

                t0 = time.perf_counter()
                motions = self._pose_all(fi, run, report)
                t1 = time.perf_counter()
                changed = False
                if keyed:  # the rules' parameters at this frame; a change wakes still colliders
                    before = rp if fi > run.next else self._rules_at(max(fi - 1, 0))
                    rp = self._rules_at(fi)
                    changed = not rp.same_as(before)
                if own:
                    self._own_rules(motions, fi, rp, own, keyed)
                if self.input.softness is not None:  # painted softness at this frame (shot.softness)
                    changed = self.input.softness.apply(state, self.frames[fi]) or changed
                steps = settle.steps_between(self.frames[fi - 1] if fi else None, self.frames[fi],
                                             rp.settle_rate, self.fps)
                st = step(state, self.face_heights, motions, rp, run.locked,
                          ledger=run.ledger, previous=run.windows, ceiling=self.ceiling,
                          rules_changed=changed, settle_steps=steps, active=run.active,
                          accrual=accrued and accrued.due(self.frames[fi - 1] if fi else None, self.frames[fi]))
                run.windows = st.windows
                if rebake is not None:  # the artist's edits at this frame are its state
                    rebake.apply(session, self.frames[fi], rp)
                    if state.outline is not None:  # an edit's edges stay on the grid
                        outline.release(state)
                fr = FrameReport(self.frames[fi], st.carved_faces_new,
                                 {m.posed.name: [ts for ts, _ in m.samples] for m in motions},
                                 st.carved_volume_new, cases=st.cases,
                                 inside_queries=st.inside_queries,
                                 refilled_volume_new=st.refilled_voxels * voxel,
                                 settled_volume_new=st.settled_voxels * voxel,
                                 accumulated_volume_new=st.accumulated_voxels * voxel + st.accumulated_displaced)
                run.touched |= st.touched
                run.carved_volume += st.carved_volume_new
                run.carved_faces += st.carved_faces_new
                run.displaced += st.displaced_delta
                run.refilled_volume, run.settled_volume, run.accumulated_volume = (
                    None if v is None else v + d
                    for v, d in ((run.refilled_volume, fr.refilled_volume_new),
                                 (run.settled_volume, fr.settled_volume_new),
                                 (run.accumulated_volume, fr.accumulated_volume_new)))
                fr.displaced_volume_total = run.displaced
                report.seconds["posing"] += t1 - t0
                report.seconds["collision"] += st.seconds_collision
                report.seconds["rules"] += st.seconds_rules

                t2 = time.perf_counter()
                dirty = state.take_dirty()
                if accrued is not None:  # (an edit's tiles too)
                    accrued.saw(state, dirty)
                run.displaced_tiles.update((r, c) for (k, r, c), what in dirty.items()
                                           if k == 0 and POINTS in what)
                if fi >= first:  # (a frame before a re-bake's edit is OUT's, kept)
                    writer.write_frame(fr.time, dirty)
                run.next = fi + 1
                if fi >= first and session.due():
                    session.checkpoint(report.warnings)
                report.seconds["writing"] += time.perf_counter() - t2
                if rebake is None or fi > first:
                    report.frames.append(fr)
                if progress:
                    progress(fi + 1, len(self.frames), fr.time)

            t3 = time.perf_counter()
            if rebake is not None:
                rebake.finish(session)
            writer.finish()
            report.seconds["writing"] += time.perf_counter() - t3
        except BaseException as exc:
            raise (session.fail(exc) if rebake is None else rebake.fail(session, exc)) from None
        report.samples_written = writer.samples_written
        if state.outline is not None:
            report.lower_points_samples = writer.lower_points_samples
        report.seconds["skinning"] = sum(src.skinning_seconds for src in self.colliders)
        report.warnings = run.warnings(report.warnings)
        self._warn_at_end(run)
        return report

    # ------------------------------------------------------------------
    # Posing the colliders

    def _pose_all(self, fi: int, run: RunState, report: BakeReport) -> list[ColliderMotion]:
        """Every collider at frame ``fi`` and its sub-steps; one with bad data is
        skipped (``--skip-bad-frames``) or fails the bake."""
        motions = []
        for src in self.colliders:
            if not src.enabled_at(self.frames[fi]):  # keyed off: it starts afresh when keyed on
                run.prev.pop(src.path, None)
                continue
            try:
                m = self._pose_collider(src, fi, run, report)
            except ColliderFrameError as exc:
                if not self.request.skip_bad_frames:
                    raise
                self._skip(run, src, self.frames[fi], exc)
                continue
            motions.append(m)
            run.prev[src.path] = m.posed
        return motions

    def _pose_collider(self, src: ColliderGprim, fi: int, run: RunState,
                       report: BakeReport) -> ColliderMotion:
        """The collider at frame ``fi`` and at its sub-steps since the last frame.

        Every pose is taken before anything is carved, so a collider whose data
        is bad at some sub-step leaves the state untouched (--skip-bad-frames).
        """
        g, t = self.grid, self.frames[fi]
        cur = src.pose(t)
        before = run.prev.get(src.path)
        still = False
        if before is not None:
            deforming = getattr(cur.shape, "deforming", False)
            n, capped = collision.substep_count(
                before, cur, g.cell, self.params.max_substeps,
                displacement=contact_displacement(before, cur, self.ceiling) if deforming else None)
            if capped and f"substeps:{src.path}" not in report.warnings:
                report.warnings.append(f"substeps:{src.path}")
            times = substep_times(self.frames[fi - 1], t, n)
            v = velocity(before, cur)
            still = n == 1 and same_pose(before, cur)
        else:
            times, after = [t], None
            if fi + 1 < len(self.frames) and src.enabled_at(self.frames[fi + 1]):  # (not off there)
                try:
                    after = src.pose(self.frames[fi + 1])
                except ColliderFrameError:
                    if not self.request.skip_bad_frames:
                        raise
            v = velocity(None, cur, after)
        samples = [(ts, cur if ts == t else src.pose(ts)) for ts in times]
        return ColliderMotion(cur, v, samples, still, before)

    def _skip(self, run: RunState, src: ColliderGprim, t: float,
              exc: ColliderFrameError) -> None:
        """Ignore collider ``src`` at time ``t``, where its data is unusable
        (``--skip-bad-frames``).

        The collider starts afresh at its next good frame: no velocity or
        sub-steps across the bad ones. The first bad frame warns at once; the
        count of them, at the end (:meth:`_warn_at_end`).
        """
        run.prev.pop(src.path, None)
        got = run.skipped.get(src.path)
        if got is None:
            run.skipped[src.path] = [1, t, t]
            warnings.warn(f"{exc}; collider <{src.path}> is ignored at that frame "
                          f"(--skip-bad-frames), and at any other bad one", stacklevel=2)
        else:
            got[0] += 1
            got[2] = t

    def _warn_at_end(self, run: RunState) -> None:
        """The warnings of a finished bake: colliders skipped at several frames, and colliders
        that never shaped the ground."""
        for path, (count, first, last) in sorted(run.skipped.items()):
            if count > 1:
                warnings.warn(f"collider <{path}> was ignored at {count} frames, from time "
                              f"{first:g} to {last:g}, where its data is not usable "
                              f"(--skip-bad-frames)", stacklevel=2)
        span = f"{self.frames[0]:g}:{self.frames[-1]:g}"
        # (a re-bake from an edit knows the colliders' touches of its own frames only)
        checked = self.colliders if self.rebake is None or run.saved_from == 0 else []
        for src in checked:
            if src.path not in run.touched:  # (a sheet crossing the ground says so: no inside)
                message = collision.shaped_nothing(src.path, self.scene.ground.path, span,
                                                   self.window, self.face_heights,
                                                   src.poses(self.frames))
                warnings.warn(message, stacklevel=2)


def bake(request: BakeRequest, progress: ProgressFn | None = None,
         stop: threading.Event | None = None) -> BakeReport:
    """Bake ``request.input`` into ``request.output``; see :class:`Baker`."""
    return Baker(request).run(progress, stop)
