"""The cost of crash-consistent checkpoints (the save journal, ``output/journal.py``).

Run on purpose, not in the test suite::

    python benchmarks/bench_journal.py [--rounds N] [--before COMMIT] [--every E ...] [--smoke] [--results DIR] [W4 ...]

For each workload (default W4: 2,400 frames) and each ``save_every`` (default 500,
the default, and 50), ``bake()`` timed alone in a process of its own, by the code of
``--before`` (default 05bf328, before the journal) and by this code, interleaved over
N rounds (default 3): wall and CPU time, peak RSS, the saves and the time the bake
waits on them (``Author.save`` and ``Author.sync``, the journal's steps and the wait
for the last save's commit included), and (this code) the time of the journal's
steps in the bake's thread (write and fsync the journal; the final save's fsync)
and in the commit's thread (fsync the partial file, remove the journal, while the
bake goes on), and the bytes journaled. Beside them, the floor of the other
design (each checkpoint interval a layer of its own, joined at the end): one
``Export`` of the finished bake, the least a join writes. Prints a table and writes
``benchmarks/results/bench_journal.json``. ``--smoke``: W4 at its smoke size, one
``save_every`` (5), once, this tree on both sides.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

CHILD = """
import json, os, resource, sys, time, warnings
warnings.simplefilter("ignore")
""" + workloads.IMPORT_BAKE + """
import importlib
room = "output" if STAGED else "usdio"  # (before the package was grouped by stage: usdio)
authoring = importlib.import_module(f"usd_layered_ground.{room}.authoring")
inp, out, every = sys.argv[1], sys.argv[2], int(sys.argv[3])
import threading
stats = {"saves": 0, "journal_s": 0.0, "commit_thread_s": 0.0, "journal_bytes": 0, "save_s": 0.0}
has_journal = os.path.isfile(os.path.join(PKG, room, "journal.py"))  # (the code before the journal: none)
journal = importlib.import_module(f"usd_layered_ground.{room}.journal") if has_journal else None
if journal is not None:
    def timed(fn):
        def wrap(partial, *a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(partial, *a, **kw)
            finally:
                main = threading.current_thread() is threading.main_thread()
                stats["journal_s" if main else "commit_thread_s"] += time.perf_counter() - t0
        return wrap
    _begin = journal.begin
    def begin(partial):
        got = journal.crate_tail(partial)
        if got is not None:
            stats["journal_bytes"] += got[2] - got[1]
        return _begin(partial)
    journal.begin = timed(begin)
    journal.sync = timed(journal.sync)
    journal.drop = timed(journal.drop)
depth = [0]
def timed_method(cls, name, count):
    fn = getattr(cls, name)
    def wrap(self, *a, **kw):
        stats["saves"] += count
        depth[0] += 1
        t0 = time.perf_counter()
        try:
            return fn(self, *a, **kw)
        finally:
            depth[0] -= 1
            if not depth[0]:  # (a save waits on the last one's commit by sync: counted once)
                stats["save_s"] += time.perf_counter() - t0
    setattr(cls, name, wrap)
timed_method(authoring.Author, "save", 1)
if hasattr(authoring.Author, "sync"):
    timed_method(authoring.Author, "sync", 0)
p = ParamSources(above=[("bench", {"preset": "mud", "cell_size": 0.01, "layer_spacing": 0.01, "layer_count": 32,
                                   "save_every": every})])
t0, c0 = time.perf_counter(), time.process_time()
report = bake(BakeRequest(inp, out, p, stage_params=False, overwrite=True))
stats.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0, frames=len(report.frames),
             bytes=os.path.getsize(out), peak_rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
print(json.dumps(stats))
"""

EXPORT = """
import sys, time
from pxr import Sdf
layer = Sdf.Layer.OpenAsAnonymous(sys.argv[1])
t0 = time.perf_counter()
layer.Export(sys.argv[2])
print(time.perf_counter() - t0)
"""


def child(code: Path, inp: Path, out: Path, every: int) -> dict:
    out.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(code))
    res = subprocess.run([sys.executable, "-c", CHILD, str(inp), str(out), str(every)], capture_output=True,
                         text=True, env=env, cwd=str(code))
    if res.returncode:
        raise SystemExit(f"bake failed: {res.stderr.strip()[-600:]}")
    return json.loads(res.stdout.splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--before", default="05bf328")
    ap.add_argument("--every", type=int, nargs="*", default=None, help="save_every values (default 500 50)")
    ap.add_argument("names", nargs="*", default=["W4"])
    a = workloads.parse(ap, argv)
    a.every = a.every or ([5] if a.smoke else [500, 50])
    unknown = [n for n in a.names if n not in workloads.WORKLOADS]
    if unknown:
        ap.error(f"no workload {unknown[0]!r} (known: {', '.join(workloads.WORKLOADS)})")
    n_rounds = workloads.rounds(a)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with workloads.code_before(a.before, tmp / "before", a.smoke) as before:
            for name in a.names:
                inp = tmp / f"{name}.usda"
                workloads.build(name, inp, a.smoke)
                for every in a.every:
                    runs = {"before": [], "after": []}
                    for _ in range(n_rounds):
                        for which, code in (("before", before), ("after", workloads.ROOT)):
                            runs[which].append(child(code, inp, tmp / f"{which}.usdc", every))
                    ex = subprocess.run([sys.executable, "-c", EXPORT, str(tmp / "after.usdc"),
                                         str(tmp / "joined.usdc")], capture_output=True, text=True, check=True)
                    med = {w: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for w, rs in runs.items()}
                    results.append({"workload": name, "save_every": every, "rounds": n_rounds, **med,
                                    "join_floor_export_s": float(ex.stdout), "runs": runs})
    print(f"{'load':5} {'every':>5} {'saves':>5} {'wall b/a s':>12} {'cpu b/a s':>12} {'saves b/a s':>12} "
          f"{'journal s':>9} {'commit s':>8} {'journal MiB':>11} {'MiB out':>8} {'RSS b/a MiB':>12} {'join floor s':>12}")
    for r in results:
        b, f = r["before"], r["after"]
        print(f"{r['workload']:5} {r['save_every']:>5} {f['saves']:>5.0f} {b['wall_s']:>5.2f}/{f['wall_s']:<6.2f} "
              f"{b['cpu_s']:>5.2f}/{f['cpu_s']:<6.2f} {b['save_s']:>5.2f}/{f['save_s']:<6.2f} "
              f"{f['journal_s']:>9.3f} {f['commit_thread_s']:>8.3f} {f['journal_bytes'] / 2**20:>11.2f} "
              f"{f['bytes'] / 2**20:>8.1f} {b['peak_rss'] / 2**20:>5.0f}/{f['peak_rss'] / 2**20:<6.0f} "
              f"{r['join_floor_export_s']:>12.2f}")
    workloads.write_result("bench_journal.json", results, workloads.results_dir(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
