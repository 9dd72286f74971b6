"""The inside test of an open body against the same body closed.

Run on purpose, not in the test suite::

    python benchmarks/bench_open_mesh.py [--rounds N] [--calls M] [--smoke] [--results DIR]

The body: a 1.7 m tall ellipsoid of 20,480 triangles (a subdivided
icosphere) with two separate closed shells (eyes). Open, it has holes at the
neck, the wrists and the waist (four boundary loops); the *sole* variant
adds an opening at the bottom, in the ground, where every layer's points sit
next to a hole (the worst case: the caps' winding number is summed there).
Closed: the same triangles before the holes were cut.

Its feet sink 3 cm into a 512 x 512-face ground with 1 cm cells and 32 layers
1 cm apart: ``core.collision.collide`` issues its queries (the faces under
the body's bound, in the layers it reaches), with no USD. Each case is
timed as a rigid mesh (closed: embree rays; open: the column scanline with
caps) and as a deforming one, the shape built again at each call as a bake
does per sample (closed and open: the column scanline); the deforming open
body also with its boundary found again at every sample (when the previous
sample's topology does not carry it). The cases run side by side in N
interleaved rounds of M calls each; the medians are printed in ms per call,
with the ratio open / closed. libigl's fast winding number
(``igl.fast_winding_number``, its tree built per call) and exact winding
number on the same points are printed beside them, and the answers of every
open case are checked against the exact winding number. It writes
``benchmarks/results/bench_open_mesh.json``. ``--smoke``: the body a sixteenth
as fine (1,920 triangles with its eyes), one round of one call.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import igl
import numpy as np
import trimesh

from usd_layered_ground.core.collision import Posed, collide
from usd_layered_ground.core.grid import Grid
from usd_layered_ground.core.shapes import MeshShape, Topology

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

HOLES = [((0.0, 0.0, 1.67), 0.08), ((0.25, 0.0, 0.9), 0.05), ((-0.25, 0.0, 0.9), 0.05),
         ((0.0, 0.15, 0.45), 0.05)]
SOLE = ((0.06, 0.0, -0.03), 0.05)


def body(holes: list, subdivisions: int = 5) -> tuple[np.ndarray, np.ndarray]:
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = ico.vertices * [0.25, 0.15, 0.85] + [0.0, 0.0, 0.82]  # 1.7 m tall, 3 cm into the ground
    f = ico.faces
    centre = v[f].mean(axis=1)
    cut = np.zeros(len(f), dtype=bool)
    for c, r in holes:
        cut |= np.linalg.norm(centre - c, axis=1) < r
    vs, fs = [v], [f[~cut]]
    eye = trimesh.creation.icosphere(subdivisions=2)
    for x in (-0.05, 0.05):
        fs.append(eye.faces + sum(len(a) for a in vs))
        vs.append(eye.vertices * 0.02 + [x, 0.14, 1.5])
    return np.vstack(vs), np.vstack(fs)


def main(argv: list[str] | None = None) -> int:
    ap = workloads.bench_options(argparse.ArgumentParser(description=__doc__.split("\n")[0]))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=20)
    args = workloads.parse(ap, argv)
    if args.smoke:
        args.rounds, args.calls = 1, 1
    sub = 3 if args.smoke else 5
    grid = Grid(-2.56, -2.56, 0.01, 0.01, 512, 512, 32, 0.01, 64)
    heights = np.zeros((512, 512))
    meshes = {"closed": body([], sub), "open": body(HOLES, sub), "open, sole": body(HOLES + [SOLE], sub)}

    def rigid(name):
        v, f = meshes[name]
        posed = Posed(name, MeshShape(v, f), np.eye(4), v)
        return lambda: collide(grid, heights, posed)

    def deforming(name, topology=None):
        v, f = meshes[name]
        first = MeshShape(v, f, deforming=True)
        topo = first.topology if topology is None else topology
        return lambda: collide(grid, heights, Posed(name, MeshShape(v, f, deforming=True, topology=topo),
                                                    np.eye(4), v))

    cases = {
        ("rigid", "closed"): rigid("closed"),
        ("rigid", "open"): rigid("open"),
        ("rigid", "open, sole"): rigid("open, sole"),
        ("deforming", "closed"): deforming("closed"),
        ("deforming", "open"): deforming("open"),
        ("deforming", "open, sole"): deforming("open, sole"),
        ("deforming, boundary per sample", "open"): deforming("open", Topology(False, False)),
        ("deforming, boundary per sample", "open, sole"): deforming("open, sole", Topology(False, False)),
    }
    # The query points collide issues, and the answers checked against the exact winding number.
    queries = {}
    for name, (v, f) in meshes.items():
        shape = MeshShape(v, f)
        lo, hi = Posed(name, shape, np.eye(4), v).ground_bounds
        j0, j1, i0, i1 = grid.face_window(lo[0], lo[1], hi[0], hi[1], grow=1)
        k1 = int(np.floor(-lo[2] / grid.spacing + 1e-9))
        xs = grid.x0 + grid.du * (np.arange(i0, i1) + 0.5)
        ys = grid.y0 + grid.dv * (np.arange(j0, j1) + 0.5)
        pts = np.stack(np.broadcast_arrays(xs[None, None, :], ys[None, :, None],
                                           -grid.spacing * np.arange(k1 + 1)[:, None, None]), axis=-1)
        queries[name] = (pts.reshape(-1, 3), (k1 + 1, j1 - j0, i1 - i0), (j0, i0))
    for (kind, name), fn in cases.items():
        if name == "closed":
            continue
        pts, shp, (j0, i0) = queries[name]
        v, f = meshes[name]
        expect = (igl.winding_number(v, f, pts) > 0.5).reshape(shp)
        got = np.zeros(shp, dtype=bool)
        for h in fn():
            a0, a1, b0, b1 = h.window
            got[h.layer, a0 - j0:a1 - j0, b0 - i0:b1 - i0] |= h.mask
        assert np.array_equal(got, expect), f"{kind} {name}: answers differ from the exact winding number"
    v, f = meshes["open"]
    pts = queries["open"][0]
    cases[("libigl fast winding number", "open")] = lambda: igl.fast_winding_number(v, f, pts)
    cases[("libigl exact winding number", "open")] = lambda: igl.winding_number(v, f, pts)
    heavy = {("libigl exact winding number", "open")}

    times = {c: [] for c in cases}
    for fn in cases.values():
        fn()  # warm up: embree scenes, k-d trees, imports
    for _ in range(args.rounds):
        for c, fn in cases.items():
            n = min(2, args.calls) if c in heavy else args.calls
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            times[c].append((time.perf_counter() - t0) / n * 1e3)
    med = {c: float(np.median(t)) for c, t in times.items()}
    print(f"body: {len(meshes['closed'][1])} triangles closed, {len(meshes['open'][1])} open; "
          f"{len(queries['open'][0])} query points ({queries['open'][1][0]} layers x "
          f"{queries['open'][1][1]} x {queries['open'][1][2]} faces); {args.rounds} rounds of "
          f"{args.calls} calls, medians")
    print(f"{'path':32} {'body':12} {'ms/call':>9} {'open/closed':>12}")
    for (kind, name), ms in med.items():
        base = med.get((kind.split(",")[0] if kind.startswith("deforming") else kind, "closed"))
        if kind.startswith("libigl"):
            base = med[("deforming", "closed")]
        ratio = f"{ms / base:.2f}x" if base and name != "closed" else ""
        print(f"{kind:32} {name:12} {ms:9.2f} {ratio:>12}")
    print("(libigl rows: ratio to the deforming closed body)")
    workloads.write_result("bench_open_mesh.json", {f"{k} / {n}": {"ms": med[(k, n)], "rounds": times[(k, n)]}
                                                    for k, n in med}, workloads.results_dir(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
