"""The benchmarks' smoke runs: every script of benchmarks/ still runs, on this tree, in seconds.

Each ``benchmarks/bench_*.py`` and ``check_*.py`` runs with ``--smoke`` (tiny sizes,
one round, this tree on both sides of a before/after comparison: no history
needed) in a process of its own, its JSON sent to a temporary ``--results``
folder. A run passes when it exits 0, prints its table (a line only a finished
run prints, with its figures) and writes its JSON; and no run touches
``benchmarks/results``. What the figures say is not checked: they are tiny runs
on a shared machine. The Blender ones need bpy (``benchmarks/.venv-blender`` or
``$USDLAYER_BPY_VENV``, as tests/dcc/test_blender.py finds it) and skip without it;
nothing is installed here.

The runs start early, so that they take little of the suite's wall time: one at a
time from the end of collection (``start``, from tests/conftest.py), in the core the
rest of the suite mostly leaves idle, and two at a time once this module's tests
begin. The Blender ones join when bpy is there: at the start if it is already
installed, else when this module begins (tests/dcc/test_blender.py installs it first).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
BPY_VENV = Path(os.environ.get("USDLAYER_BPY_VENV") or BENCH / ".venv-blender")
NUM = r"-?\d+\.\d+"


@dataclass(frozen=True)
class Smoke:
    script: str
    #: patterns (re.MULTILINE) the output must match: the table's lines, with their figures
    table: tuple[str, ...]
    #: the JSON it writes into --results, or None (a check, or bench_indexed: it prints only)
    result: str | None
    blender: bool = False  #: needs bpy
    args: tuple[str, ...] = ()
    #: about the CPU seconds it takes: the costliest start first (the order of the runs alone)
    cost: float = 2

    def __str__(self) -> str:
        return self.script.removesuffix(".py")


SMOKES = [
    Smoke("bench_bake.py", (rf"^  bake / numpy floor +{NUM}$", rf"^  writer floor +{NUM} s \([\d,]+ bytes\)$"),
          "bench_bake.json"),
    Smoke("bench_workloads.py", (r"^ +ms/frame +pose", rf"^W3 +{NUM} ", rf"^W6 +{NUM}( +{NUM}){{8}} "),
          "workloads.json", cost=5),
    Smoke("bench_blender.py", (rf"^  on disk, CPU time +{NUM} +{NUM} \({NUM}\) +{NUM} \({NUM}\)$",
                               r"^target \(32 layers, in memory"), "blender.json", blender=True, cost=4),
    Smoke("bench_blender_scale.py", (rf"tile +16, tiles-full : import +{NUM} s, .* [1-9]\d* animated",
                                     rf"tile +16, merged +: import +{NUM} s, .* [1-9]\d* animated"),
          "blender_scale.json", blender=True, cost=5),
    Smoke("check_blender_import.py", (r"^\d+ tiles x 2 frames compared \(\d+ pairs\)",
                                      r"^Blender import matches USD$"), None, blender=True, cost=3),
    Smoke("bench_compute.py", (r"^median s +cpu +wall", rf"^after/before +{NUM} .*round ratios' median {NUM}"),
          "bench_compute_W1.json"),
    Smoke("bench_crowd.py", (r"^ms/frame +cpu +wall", rf"^W8/4 +{NUM} +{NUM}",
                             rf"^  W8 / 4 / W6 \(cpu\) +{NUM} +target <= 1", rf"^  W6i / W6, frames 1-2 \(cpu\) +{NUM}"),
          "bench_crowd.json", cost=4),
    Smoke("bench_holes.py", (r"^W1 +bytes MB opacity", r"^ball_drop +bytes MB opacity .* time s opacity"),
          "holes.json"),
    Smoke("bench_indexed.py", (r"^W1 flat +[\d,]+ bytes", r"^W1 indexed displayOpacity +[\d,]+ bytes \(\d\.\d+x\)"),
          None, cost=4),
    Smoke("bench_journal.py", (r"^load +every +saves", rf"^W4 +5 +\d+ +{NUM}/{NUM}"), "bench_journal.json"),
    Smoke("bench_layers.py", (rf"^  after +cpu +{NUM} +{NUM} +{NUM} +ms/frame$",
                              rf"^  after / before \(cpu\): per crossed layer {NUM}"), "layers.json", cost=4),
    Smoke("bench_open_mesh.py", (rf"^deforming, boundary per sample +open, sole +{NUM} +{NUM}x$",
                                 rf"^libigl exact winding number +open +{NUM}"), "bench_open_mesh.json"),
    Smoke("bench_outline.py", (rf"^contour / cells +{NUM} +{NUM} .*cpu: rounds' median {NUM}",
                               r"^W6 bytes: cells [\d,]+ +contour [\d,]+ .*1\.1 x cells \+ those = [\d,]+: (NOT )?met$"),
          "bench_outline.json", cost=2.5),
    Smoke("bench_rebake.py", (rf"^    beyond the floor +re-bake {NUM} s", rf"^    with start-up +re-bake / full {NUM}"),
          "bench_rebake.json", cost=4.5),
    Smoke("bench_refine.py", (rf"^  refine 2 +{NUM} ms/frame", rf"^  off / before: {NUM}; added: refine 2"),
          "refine.json", cost=3),
    Smoke("bench_regions.py", (rf"^  --workers 2: regions +{NUM} s$",
                               r"every merged bake identical to the serial one$"), "regions.json", cost=11),
    Smoke("bench_workers.py", (rf"^  --workers 2, after +{NUM} s wall \({NUM}x\)",
                               rf"^  bare 2-worker cluster, forked : process +{NUM} s",
                               r"^every --workers bake identical to the serial one$"), "workers.json", cost=8),
    Smoke("bench_rest_layout.py", (rf"^  class per size +define +{NUM} s",
                                   rf"^  class per size / contract: start .* open {NUM}$"), "rest_layout.json"),
    Smoke("bench_settle.py", (rf"^  both +{NUM} ms/frame$", rf"^  off / before: {NUM}; added: both [+-]{NUM} ms/frame$"),
          "settle.json", cost=3.5),
    Smoke("bench_still.py", (rf"^still mesh collider: {NUM} ms per frame after the first",), "still.json"),
    Smoke("bench_w7.py", (rf"^  big, no st +process +{NUM} s", rf"^  peak above the bare process +{NUM} +target"), "w7.json",
          cost=3.3),
    Smoke("bench_writer.py", (rf"^  process +bake {NUM} s wall", rf"^  process / inline wall {NUM}$"),
          "bench_writer.json", cost=3.3),
    Smoke("check_numerics.py", (r"^\| ball_drop-mud +\| identical", r"^1 cases x 1 kernels: every bake identical"),
          None),
]


def bpy_present() -> bool:
    py = BPY_VENV / "bin" / "python"
    return py.exists() and subprocess.run([str(py), "-c", "import bpy"], capture_output=True).returncode == 0


def _results_listing() -> dict[str, float]:
    where = BENCH / "results"
    return {p.name: p.stat().st_mtime for p in where.iterdir()} if where.is_dir() else {}


@dataclass
class Ran:
    code: int
    out: str
    err: str
    seconds: float
    results: Path


def run(smoke: Smoke, results: Path, bpy: bool, started: list | None = None) -> Ran:
    args = list(smoke.args)
    if smoke.result is not None:
        args += ["--results", str(results)]
    if smoke.script == "bench_indexed.py" and not bpy:
        args.append("--no-blender")  # its Blender part alone needs bpy
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, str(BENCH / smoke.script), "--smoke", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=results, env=env)
    if started is not None:
        started.append(proc)
    try:
        out, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return Ran(proc.returncode, out, err, time.perf_counter() - t0, results)


class Runs:
    """The selected smoke runs: a queue (costliest first) and the lanes that take from it."""

    def __init__(self, wanted: list[Smoke]):
        self.wanted = {s.script: s for s in wanted}
        self.futures: dict[str, Future] = {}
        self.queue: list[Smoke] = []
        self.bpy: bool | None = None  #: None: not looked for yet
        self.lock = threading.Lock()
        self.stopping = False
        self.procs: list[subprocess.Popen] = []
        self.lanes: list[threading.Thread] = []
        self.active = 0  #: lanes taking from the queue (changed under the lock)
        self.tmp = Path(tempfile.mkdtemp(prefix="usdlayer-smoke-"))
        self.before = _results_listing()

    def offer(self, bpy: bool) -> None:
        """Queue each wanted run not queued yet that can run as it would with ``bpy``
        known: the Blender ones, and bench_indexed (its Blender part), wait until it is."""
        with self.lock:
            if bpy:
                self.bpy = True
            for s in self.wanted.values():
                if s.script not in self.futures and (self.bpy is not None or not uses_bpy(s)) \
                        and (self.bpy or not s.blender):
                    self.futures[s.script] = Future()
                    self.queue.append(s)
            self.queue.sort(key=lambda s: -s.cost)

    def lanes_at_least(self, n: int) -> None:
        """Start lanes until ``n`` take from the queue."""
        with self.lock:
            while self.active < n and not self.stopping:
                self.active += 1
                t = threading.Thread(target=self._take, daemon=True)
                self.lanes.append(t)
                t.start()

    def _take(self) -> None:
        if self.bpy is None and any(uses_bpy(s) for s in self.wanted.values()) and bpy_present():
            self.offer(bpy=True)  # installed already: the Blender ones need not wait
        while True:
            with self.lock:
                if self.stopping or not self.queue:
                    self.active -= 1
                    return
                s = self.queue.pop(0)
                fut = self.futures[s.script]
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                where = self.tmp / str(s)
                where.mkdir()
                fut.set_result(run(s, where, bool(self.bpy), self.procs))
            except BaseException as e:  # noqa: BLE001 - said by the test that waits for it
                fut.set_exception(e)

    def result(self, script: str) -> Ran:
        """The run of ``script``, once it has run."""
        self.lanes_at_least(1)
        return self.futures[script].result()

    def stop(self) -> None:
        """End the lanes: nothing more starts, a run under way is killed, the folder goes."""
        with self.lock:
            self.stopping = True
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
        for t in self.lanes:
            t.join(60)
        shutil.rmtree(self.tmp, ignore_errors=True)


def uses_bpy(smoke: Smoke) -> bool:
    """Whether what ``smoke`` runs depends on bpy being there."""
    return smoke.blender or smoke.script == "bench_indexed.py"


#: this session's runs (``start``), or None before collection ends
RUNS: Runs | None = None


def start(items) -> None:
    """From tests/conftest.py once collection ends: queue the selected runs and start one lane.
    The Blender ones are queued now only if bpy is installed already."""
    global RUNS
    here = Path(__file__).resolve()
    wanted = [item.callspec.params["smoke"] for item in items
              if Path(item.path).resolve() == here and hasattr(item, "callspec")
              and "smoke" in item.callspec.params]
    if not wanted:
        return
    RUNS = Runs(wanted)
    RUNS.offer(bpy=False)
    RUNS.lanes_at_least(1)


def stop() -> None:
    """From tests/conftest.py as the session ends."""
    global RUNS
    if RUNS is not None:
        RUNS.stop()
        RUNS = None


@pytest.fixture(scope="module")
def bpy() -> bool:
    return bpy_present()


@pytest.fixture(scope="module")
def runs(request, bpy) -> Runs:
    """Every selected smoke run, two at a time from here on."""
    if RUNS is None:  # collected without tests/conftest.py's hook
        start(request.session.items)
    assert RUNS is not None
    RUNS.bpy = RUNS.bpy or bpy
    RUNS.offer(bpy)
    RUNS.lanes_at_least(2)
    yield RUNS
    for script in list(RUNS.futures):
        RUNS.result(script)
    assert _results_listing() == RUNS.before, "a smoke run wrote into benchmarks/results"


def test_every_benchmark_has_a_smoke_run():
    scripts = {p.name for p in BENCH.glob("bench_*.py")} | {p.name for p in BENCH.glob("check_*.py")}
    assert scripts == {s.script for s in SMOKES}


def test_every_workload_builds_at_its_smoke_size(tmp_path):
    """The smoke runs build some workloads; each of the others is built here, at its smoke size."""
    from pxr import Usd

    from benchmarks import workloads

    assert set(workloads.SMOKE) == set(workloads.WORKLOADS)
    for name in workloads.WORKLOADS:
        kw = workloads.workload_kw(name, smoke=True)
        meta = workloads.build(name, tmp_path / f"{name}.usda", smoke=True)
        stage = Usd.Stage.Open(str(tmp_path / f"{name}.usda"))
        assert meta["layers"] == 32
        assert stage.GetEndTimeCode() - stage.GetStartTimeCode() + 1 == kw["frames"] * kw.get("slow", 1), name
        assert stage.GetPrimAtPath("/World/Ground"), name


@pytest.mark.parametrize("smoke", SMOKES, ids=str)
def test_smoke(smoke: Smoke, runs, bpy):
    if smoke.blender and not bpy:
        pytest.skip(f"{smoke.script} needs bpy 5.0.1, and {BPY_VENV} (benchmarks/.venv-blender or "
                    f"$USDLAYER_BPY_VENV) has none; the smoke runs install nothing (tests/dcc/test_blender.py does)")
    ran = runs.result(smoke.script)
    said = f"{smoke.script} --smoke, {ran.seconds:.1f} s, exit {ran.code}:\n{ran.out[-3000:]}\n{ran.err[-3000:]}"
    assert ran.code == 0, said
    for pattern in smoke.table:
        assert re.search(pattern, ran.out, re.MULTILINE), f"no line matches {pattern!r}\n{said}"
    if smoke.result is not None:
        path = ran.results / smoke.result
        assert path.is_file() and f"wrote {path}" in ran.out, said
        assert json.loads(path.read_text()), f"{path} is empty"
    print(f"{smoke.script} --smoke: {ran.seconds:.1f} s")
