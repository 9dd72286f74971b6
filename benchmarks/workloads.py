"""The benchmark workloads W1-W6, W6c, W6i, W8 (a crowd), W9 and the harness that measures them.

Each workload builds its own input stage, bakes it in a child process (so the
peak resident memory is its own), then replays the bake's own output into a
fresh layer in another child process: the *writer floor*, the cost of
authoring and saving the same samples with nothing computed.

Every benchmark also has a ``--smoke`` mode (:func:`bench_options`): tiny sizes
(:data:`SMOKE`), one round, this tree on both sides of a before/after comparison
(no ``git worktree``, so a shallow clone runs it), its JSON into ``--results`` or a
temporary folder. It says the benchmark still runs, not what it measures;
``tests/test_benchmarks_smoke.py`` runs every one so.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CELL = 0.01  # metres: every workload's grid has 1 cm faces and 1 cm layers
RADIUS = 0.08


def tunnel_path(half: float, frames: int, slow: int = 1):
    """Down, under and up: (time, (x, y, h)) keys over ``frames`` (x ``slow``)."""
    n = frames * slow
    a, b = int(n * 0.25), int(n * 0.75)
    return [(1, (-0.7 * half, 0.0, 0.15)), (a, (-0.45 * half, 0.0, -0.15)),
            (b, (0.45 * half, 0.0, -0.15)), (n, (0.7 * half, 0.0, 0.15))]


def _lerp(keys, t):
    for (ta, a), (tb, b) in zip(keys, keys[1:]):
        if ta <= t <= tb:
            u = (t - ta) / (tb - ta)
            return np.array(a) + u * (np.array(b) - np.array(a))
    return np.array(keys[-1][1])


def make_w1(path: Path, *, size=256, frames=240, slow=1, colliders=1, mesh=False, mesh_count=160) -> dict:
    from pxr import Gf, UsdGeom, Vt

    from samples import authoring as A

    n = frames * slow
    st = A.new_stage(str(path), up="Z", start=1, end=n)
    A.add_ground(st, "/World/Ground", size=(size * CELL, size * CELL))
    half = 256 * CELL / 2  # the same path on every ground: W1's
    if mesh:
        import trimesh

        # 51,200 faces (2 x mesh_count ** 2)
        blob = trimesh.creation.capsule(height=0.08, radius=RADIUS, count=[mesh_count, mesh_count])
        keys = tunnel_path(half, frames, slow)
        m = A.add_mesh(st, "/World/Blob", blob.vertices, blob.faces)
        attr = m.GetPointsAttr()
        attr.Clear()
        v0 = blob.vertices
        for t in range(1, n + 1):
            wobble = 1.0 + 0.15 * math.sin(t / 6.0) * (v0[:, 2] / (RADIUS + 0.04))
            v = v0 * np.array([1.0, 1.0, 1.0])
            v[:, 0] *= wobble
            attr.Set(Vt.Vec3fArray.FromNumpy((v + _lerp(keys, t)).astype(np.float32)), t)
    elif colliders == 1:
        A.add_sphere(st, "/World/Ball", RADIUS, tunnel_path(half, frames, slow))
    else:
        for c in range(colliders):
            # eight W1 tunnels side by side across a ground four times W1's width
            y = ((c + 0.5) / colliders - 0.5) * size * CELL
            keys = [(t, (x, y, h)) for t, (x, _, h) in tunnel_path(half, frames, slow)]
            A.add_sphere(st, f"/World/Ball_{c}", RADIUS, keys)
    st.Save()
    return {"layers": 32}


def make_w6(path: Path, *, closed: bool = False, frames: int = 96, triangles: int = 20_000,
            size: int = 512) -> dict:
    """The walker of samples/walk.usda at W6's size: a 20,000-triangle biped
    1.7 m tall, skinned by UsdSkel, walking at 1.2 m/s with root motion, its
    feet planting 3 cm deep, across a 512 x 512-face ground. Its body is open
    (cuffs, neck, a hole, separate shells) unless ``closed`` (every opening capped)."""
    from samples.make_samples import make_walk

    info = make_walk(str(path), triangles=triangles, height=1.7, speed=1.2, frames=frames, fps=24.0,
                     ground=(size * CELL, size * CELL), sink=0.03, closed=closed)
    return {"layers": 32, **info}


def make_w6i(path: Path, **kw) -> dict:
    """W6's walker with its body as production bodies come (samples/crowd.py
    production_body): a tenth of its faces wound the other way, four fins on
    edges and a small shell pinched on at a vertex (non-manifold vertices)."""
    from samples.crowd import production_body

    info = make_w6(path, **kw)
    return {**info, **production_body(str(path))}


def make_w8(path: Path, *, walkers: int = 16, frames: int = 96, triangles: int = 20_000,
            size: int = 2048, aligned: bool = False) -> dict:
    """The crowd (samples/crowd.py make_crowd): ``walkers`` W6 walkers, instanceable
    SkelRoots of one referenced walker asset, each binding its own SkelAnimation (a
    reference to one in-place walk cycle, offset in time) on its instance root and
    walking its own line (its instance root's transform animated), across a
    ``size`` x ``size``-face ground; ``aligned``: every walker heading along +x, as W6's does."""
    from samples.crowd import make_crowd

    info = make_crowd(str(path), walkers=walkers, frames=frames, triangles=triangles, height=1.7, speed=1.2,
                      fps=24.0, ground=(size * CELL, size * CELL), sink=0.03,
                      headings=[0.0] * walkers if aligned else None)
    return {"layers": 32, **info}


def usdskel_floor(path: Path) -> dict:
    """usd-core's own skinning of a stage's skinned meshes at every frame, alone:
    UsdSkel.Cache, ComputeSkinningTransforms and ComputeSkinnedPoints, then the
    skeleton's world transform applied with numpy. The least any bake that
    skins with UsdSkel pays per frame."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    t0 = time.perf_counter()
    stage = Usd.Stage.Open(str(path))
    opened = time.perf_counter() - t0
    t0 = time.perf_counter()
    cache, targets, proxies = UsdSkel.Cache(), [], Usd.TraverseInstanceProxies()
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(prim), proxies)
            for b in cache.ComputeSkelBindings(UsdSkel.Root(prim), proxies):
                q = cache.GetSkelQuery(b.GetSkeleton())
                targets += [(b.GetSkeleton(), q, s, UsdGeom.Mesh(s.GetPrim()).GetPointsAttr().Get())
                            for s in b.GetSkinningTargets()]
    setup = time.perf_counter() - t0
    frames = range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1)
    t0 = time.perf_counter()
    n = 0
    for t in frames:
        for skel, q, s, rest in targets:
            p = Vt.Vec3fArray(rest)
            if not s.ComputeSkinnedPoints(q.ComputeSkinningTransforms(t), p, t):
                raise RuntimeError(f"UsdSkel could not skin <{s.GetPrim().GetPath()}> at {t}")
            m = np.asarray(skel.ComputeLocalToWorldTransform(t))
            world = np.asarray(p, dtype=np.float64) @ m[:3, :3] + m[3, :3]
            n += len(world)
    skin = time.perf_counter() - t0
    return {"open_s": opened, "setup_s": setup, "frames": len(frames), "points_skinned": n,
            "ms_per_frame": 1000 * skin / len(frames)}


WORKLOADS = {
    "W1": ("a sphere tunnels down, under and up; 256 x 256 faces, 32 layers, 240 frames",
           dict(size=256, frames=240)),
    "W2": ("W1 on 512 x 512 faces (4x the area), same path", dict(size=512, frames=240)),
    "W3": ("W1 with a 51,200-triangle deforming mesh (points time-sampled)",
           dict(size=256, frames=240, mesh=True)),
    "W4": ("W1 slowed ten times: 2,400 frames", dict(size=256, frames=240, slow=10)),
    "W5": ("1024 x 1024 faces, 32 layers, 8 colliders at once", dict(size=1024, frames=240, colliders=8)),
    "W9": ("eight lanes: W5's eight colliders, each on its own W1 path, over 512 x 512 faces, 32 layers",
           dict(size=512, frames=240, colliders=8)),
    "W6": ("a skinned, open 20,000-triangle biped walks 96 frames at 1.2 m/s; 512 x 512 faces, 32 layers",
           dict(closed=False)),
    "W6c": ("W6 with the body closed (its openings capped)", dict(closed=True)),
    "W6i": ("W6 with a tenth of its faces wound the other way and a few non-manifold vertices (fins, "
            "a pinched shell)", dict(closed=False)),
    "W8": ("a crowd: sixteen W6 walkers, instanced (one prototype), each its own offset of one walk "
           "cycle and its own path; 2048 x 2048 faces, 32 layers, 96 frames", dict(walkers=16, size=2048)),
}
#: How each workload's input is built (make_w1 unless named here).
BUILDERS = {"W6": make_w6, "W6c": make_w6, "W6i": make_w6i, "W8": make_w8}
#: Each workload at its ``--smoke`` size: the same builder and path, a ground of tens
#: of faces, a few frames (W1's ball still tunnels under the middle of every ground).
SMOKE = {
    "W1": dict(size=32, frames=8),
    "W2": dict(size=48, frames=8),
    "W3": dict(size=32, frames=8, mesh=True, mesh_count=12),
    "W4": dict(size=32, frames=4, slow=3),
    "W5": dict(size=64, frames=8, colliders=2),
    "W9": dict(size=128, frames=8, colliders=4),
    "W6": dict(closed=False, frames=6, triangles=1500, size=96),
    "W6c": dict(closed=True, frames=6, triangles=1500, size=96),
    "W6i": dict(closed=False, frames=6, triangles=1500, size=96),
    "W8": dict(walkers=4, frames=6, triangles=1500, size=160),
}


def workload_kw(name: str, smoke: bool = False) -> dict:
    """The builder's keywords of workload ``name``: its own, or its :data:`SMOKE` size."""
    return dict(SMOKE[name] if smoke else WORKLOADS[name][1])


def build(name: str, path: Path, smoke: bool = False) -> dict:
    """Build workload ``name``'s input at ``path`` (its smoke size with ``smoke``)."""
    return BUILDERS.get(name, make_w1)(path, **workload_kw(name, smoke))


def bench_options(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--smoke`` and ``--results`` to a benchmark's arguments."""
    ap.add_argument("--smoke", action="store_true",
                    help="tiny sizes, one round, this tree on both sides of a comparison: that it runs, in "
                         "seconds, not what it measures (the JSON goes to --results or a temporary folder)")
    ap.add_argument("--results", type=Path, default=None,
                    help="where the JSON goes (default benchmarks/results; with --smoke, a temporary folder)")
    return ap


def parse(ap: argparse.ArgumentParser, argv: list[str] | None = None) -> argparse.Namespace:
    """``ap.parse_args(argv)``; a smoke run says first what its figures are worth."""
    args = ap.parse_args(argv)
    if getattr(args, "smoke", False):
        print("--smoke: tiny sizes, one round, this tree alone; the figures below say that the "
              "benchmark runs, not what it measures", flush=True)
    return args


def results_dir(args: argparse.Namespace | None = None) -> Path:
    """Where a run writes its JSON: ``--results``; with ``--smoke`` a temporary folder, so a
    smoke run never replaces a measured result; else ``benchmarks/results``."""
    if args is not None and getattr(args, "results", None) is not None:
        return Path(args.results)
    if args is not None and getattr(args, "smoke", False):
        return Path(tempfile.gettempdir()) / "usdlayer-bench-smoke"
    return ROOT / "benchmarks" / "results"


def rounds(args: argparse.Namespace, name: str = "rounds") -> int:
    """``args.<name>`` (rounds, repeat), or 1 with ``--smoke``."""
    return 1 if getattr(args, "smoke", False) else getattr(args, name)


def code_before(commit: str | None, where: Path, smoke: bool = False):
    """The code before (a context manager yielding a checkout's root): ``commit`` checked
    out at ``where``, or with ``smoke`` this tree itself (no history needed)."""
    if smoke:
        print("--smoke: this tree on both sides" + (f" (not {commit})" if commit else ""), flush=True)
        _SAME_TREE_BAKES["on"] = True  # both sides' bakes alike: timed_bake runs each once
        return contextlib.nullcontext(ROOT)
    return checkout(commit, where)


def _peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


#: The bake's entry points, as a child that may run any version's code imports them: since
#: the package was grouped by stage (a52957c) in ``baking.baker``, before in ``baker``. Which
#: one is told by the package's own folder (``STAGED``, ``PKG``), not by trying: an editable
#: install of another checkout answers for a module this version lacks.
IMPORT_BAKE = """
import os as _os
import usd_layered_ground as _lg
PKG = _os.path.dirname(_os.path.abspath(_lg.__file__))
STAGED = _os.path.isdir(_os.path.join(PKG, "baking"))
if STAGED:
    from usd_layered_ground.baking.baker import BakeRequest, Baker, bake
else:  # the code before the package was grouped by stage
    from usd_layered_ground.baker import BakeRequest, Baker, bake
from usd_layered_ground.params import ParamSources
"""


def child_bake(inp: str, out: str, layers: int) -> dict:
    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    p = ParamSources(above=[("benchmark", {"preset": "mud", "cell_size": CELL, "layer_spacing": CELL, "layer_count": layers})])
    t0 = time.perf_counter()
    report = bake(BakeRequest(inp, out, p, stage_params=False, overwrite=True))
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "frames": len(report.frames), "split_s": report.seconds,
            "samples": report.samples_written, "peak_rss": _peak_rss(), "bytes": os.path.getsize(out)}


def child_floor(baked: str, out: str, numpy: bool = True) -> dict:
    """Replay every spec and sample of the bake's own layer into a fresh one, and save.

    Twice: from the USD values as read (the writer floor: nothing computed,
    nothing converted), and from numpy copies of them (the numpy floor: what
    any bake that computes its values in numpy must also pay, the conversion
    into USD arrays). Each replay is timed from an empty layer to a saved file.
    """
    from pxr import Sdf

    src = Sdf.Layer.FindOrOpen(baked)
    specs = []  # read before the clock starts: the floor measures authoring and saving

    def visit(path):
        if path == Sdf.Path.absoluteRootPath or path.IsPrimVariantSelectionPath():
            return
        spec = src.GetObjectAtPath(path)
        if isinstance(spec, Sdf.PrimSpec):
            specs.append((path, "prim", (spec.specifier, spec.typeName), None))
        elif isinstance(spec, Sdf.AttributeSpec):
            samples = [(t, src.QueryTimeSample(path, t)) for t in src.ListTimeSamplesForPath(path)]
            interp = spec.GetInfo("interpolation") if spec.HasInfo("interpolation") else None
            specs.append((path, "attr", (spec.typeName, spec.variability, spec.default, interp), samples))

    src.Traverse(Sdf.Path.absoluteRootPath, visit)
    specs.sort(key=lambda s: (s[0].pathElementCount, str(s[0])))
    n_samples = sum(len(s[3]) for s in specs if s[1] == "attr")

    def replay(dst_path: str, value) -> float:
        t0 = time.perf_counter()
        dst = Sdf.Layer.CreateNew(dst_path)
        with Sdf.ChangeBlock():
            for path, kind, info, samples in specs:
                if kind == "prim":
                    parent = path.GetParentPath()
                    Sdf.PrimSpec(dst if parent == Sdf.Path.absoluteRootPath else dst.GetPrimAtPath(parent),
                                 path.name, info[0], info[1])
                else:
                    a = Sdf.AttributeSpec(dst.GetPrimAtPath(path.GetPrimPath()), path.name, info[0], info[1])
                    if info[2] is not None:
                        a.default = info[2]
                    if info[3]:
                        a.SetInfo("interpolation", info[3])
                    for t, v in samples:
                        dst.SetTimeSample(path, t, value(v))
        dst.Save()
        return time.perf_counter() - t0

    wall = replay(out, lambda v: v)
    size = os.path.getsize(out)
    if not numpy:  # the writer floor alone
        return {"wall_s": wall, "samples": n_samples, "bytes": size, "peak_rss": _peak_rss()}
    # numpy copies, made before the clock starts; FromNumpy of each is timed
    for s in specs:
        if s[1] == "attr":
            s[3][:] = [(t, (type(v), np.array(v)) if hasattr(type(v), "FromNumpy") else (None, v))
                       for t, v in s[3]]
    wall_np = replay(out + ".np.usdc", lambda tv: tv[0].FromNumpy(tv[1]) if tv[0] is not None else tv[1])
    os.unlink(out + ".np.usdc")
    return {"wall_s": wall, "numpy_wall_s": wall_np, "samples": n_samples, "bytes": size,
            "peak_rss": _peak_rss()}


def run_child(kind: str, a: str, b: str, layers: int = 32) -> dict:
    cmd = [sys.executable, "-c",
           "import json, sys; sys.path.insert(0, %r); import workloads as w; "
           "print(json.dumps(getattr(w, 'child_' + sys.argv[1])(sys.argv[2], sys.argv[3], *map(int, sys.argv[4:]))))"
           % str(Path(__file__).parent), kind, a, b] + ([str(layers)] if kind == "bake" else [])
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{kind} failed: {res.stderr.strip().splitlines()[-1] if res.stderr else res.returncode}")
    return json.loads(res.stdout.strip().splitlines()[-1])


#: Bakes IN into OUT with the parameters (JSON) and ``stage_params`` (JSON), in a process of
#: its own whose PYTHONPATH is the code under test: prints bake()'s wall and CPU seconds,
#: its frames and OUT's bytes. Only BakeRequest, bake and ParamSources: every version has them.
TIMED_BAKE = """
import json, os, sys, time, warnings
warnings.simplefilter("ignore")
""" + IMPORT_BAKE + """
inp, out, params, stage = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4])
req = BakeRequest(inp, out, ParamSources(above=[("bench", params)]), stage_params=stage, overwrite=True)
t0, c0 = time.perf_counter(), time.process_time()
report = bake(req)
print(time.perf_counter() - t0, time.process_time() - c0, len(report.frames), os.path.getsize(out))
"""


#: ``--smoke`` (:func:`code_before`): this tree on both sides, so a bake by the same code of the
#: same input with the same parameters is the same bake: :func:`timed_bake` gives its figures again
_SAME_TREE_BAKES: dict = {"on": False}


def timed_bake(code: Path, inp: Path, out: Path, params: dict, *, stage_params: bool = True) -> dict:
    """One bake by the code at ``code`` (a checkout's root), timed alone in its own process:
    ``wall_ms`` and ``cpu_ms`` per frame and OUT's ``bytes``. OUT is removed first, so every
    bake starts alike (replacing an earlier output costs its unlink). With ``--smoke``, a bake
    already timed (the other side's, the same tree) is not run again."""
    key = (str(Path(code).resolve()), str(inp), json.dumps(params, sort_keys=True), stage_params)
    if _SAME_TREE_BAKES["on"] and key in _SAME_TREE_BAKES:
        return dict(_SAME_TREE_BAKES[key])
    got = _timed_bake(code, inp, out, params, stage_params)
    if _SAME_TREE_BAKES["on"]:
        _SAME_TREE_BAKES[key] = dict(got)
    return got


def _timed_bake(code: Path, inp: Path, out: Path, params: dict, stage_params: bool) -> dict:
    out.unlink(missing_ok=True)
    env = dict(os.environ, PYTHONPATH=str(code))
    res = subprocess.run([sys.executable, "-c", TIMED_BAKE, str(inp), str(out), json.dumps(params),
                          json.dumps(stage_params)], capture_output=True, text=True, env=env, cwd=str(code))
    if res.returncode:
        raise SystemExit(f"bake failed: {res.stderr.strip()[-400:]}")
    wall, cpu, frames, size = res.stdout.split()
    return {"wall_ms": 1000 * float(wall) / int(frames), "cpu_ms": 1000 * float(cpu) / int(frames),
            "bytes": int(size)}


def before_adding(path: str) -> str:
    """The commit before the one that added ``path`` (a file of this repository)."""
    added = subprocess.run(["git", "log", "--diff-filter=A", "--format=%H", "--", path],
                           capture_output=True, text=True, cwd=ROOT, check=True).stdout.split()
    return f"{added[-1]}~1"


@contextlib.contextmanager
def checkout(commit: str, where: Path):
    """The code at ``commit``, checked out at ``where`` (a git worktree) while the block runs."""
    subprocess.run(["git", "worktree", "add", "-q", "--detach", str(where), commit], cwd=ROOT, check=True)
    try:
        yield where
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(where)], cwd=ROOT, check=False)


def write_result(name: str, out: dict, where: Path | None = None) -> Path:
    """NAME (JSON) in ``where`` (default ``benchmarks/results``; see :func:`results_dir`),
    said on stdout."""
    path = (where or results_dir()) / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2, ensure_ascii=False))
    print(f"wrote {path}")
    return path


def measure(name: str, workdir: Path, repeat: int = 1, smoke: bool = False) -> dict:
    """Bake a workload and replay its floors; with ``repeat`` > 1, interleaved
    rounds of both, and each figure is the round with the median bake time.
    ``smoke``: the workload at its :data:`SMOKE` size."""
    desc = WORKLOADS[name][0]
    inp = workdir / f"{name}.usdc"
    out, floor = workdir / f"{name}_out.usdc", workdir / f"{name}_floor.usdc"
    t0 = time.perf_counter()
    meta = build(name, inp, smoke)
    setup = time.perf_counter() - t0
    skel = usdskel_floor(inp) if name in BUILDERS else None
    rounds = []
    for _ in range(repeat):
        b = run_child("bake", str(inp), str(out), meta["layers"])
        f = run_child("floor", str(out), str(floor))
        rounds.append((b, f))
        for p in (out, floor):
            p.unlink()
    bakes = sorted(r[0]["wall_s"] for r in rounds)
    floors = sorted(r[1]["wall_s"] for r in rounds)
    np_floors = sorted(r[1]["numpy_wall_s"] for r in rounds)
    bake, fl = sorted(rounds, key=lambda r: r[0]["wall_s"])[len(rounds) // 2]
    fl = dict(fl, wall_s=floors[len(floors) // 2], numpy_wall_s=np_floors[len(np_floors) // 2])
    frames = bake["frames"]
    s = bake["split_s"]
    return {
        "workload": name, "what": desc + (" [--smoke size]" if smoke else ""), "input_setup_s": setup,
        "wall_s": bake["wall_s"], "ms_per_frame": 1000 * bake["wall_s"] / frames,
        "ms_per_frame_split": {k: 1000 * v / frames for k, v in s.items()},
        "peak_rss_mib": bake["peak_rss"] / 2 ** 20, "output_bytes": bake["bytes"],
        "samples": bake["samples"], "frames": frames,
        "floor_s": fl["wall_s"], "floor_bytes": fl["bytes"],
        "bake_over_floor": bake["wall_s"] / fl["wall_s"],
        "numpy_floor_s": fl["numpy_wall_s"], "bake_over_numpy_floor": bake["wall_s"] / fl["numpy_wall_s"],
        "rounds": repeat, "bake_walls_s": bakes, "floor_walls_s": floors,
        **({"usdskel_floor": skel} if skel else {}),
        **({"walkers": meta["walkers"]} if "walkers" in meta else {}),  # a crowd's, at its size
    }


def table(results: list[dict]) -> str:
    head = (f"{'':4} {'ms/frame':>9} {'pose':>7} {'(skin)':>7} {'collide':>8} {'rules':>7} {'write':>7} {'wall s':>7} "
            f"{'floor s':>8} {'/floor':>7} {'np fl. s':>8} {'/np fl.':>7} {'peak MiB':>9} {'MB out':>8} "
            f"{'samples':>8}")
    rows = [head]
    for r in results:
        sp = r["ms_per_frame_split"]
        rows.append(f"{r['workload']:4} {r['ms_per_frame']:9.2f} {sp.get('posing', 0.0):7.2f} "
                    f"{sp.get('skinning', 0.0):7.2f} "
                    f"{sp['collision']:8.2f} {sp['rules']:7.2f} "
                    f"{sp['writing']:7.2f} {r['wall_s']:7.2f} {r['floor_s']:8.2f} {r['bake_over_floor']:7.2f} "
                    f"{r['numpy_floor_s']:8.2f} {r['bake_over_numpy_floor']:7.2f} "
                    f"{r['peak_rss_mib']:9.0f} {r['output_bytes'] / 1e6:8.1f} {r['samples']:8,}")
    return "\n".join(rows)
