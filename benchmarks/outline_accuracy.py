"""Hole outlines' accuracy on W6's feet: the edge vertices against the body's contour, from the mesh.

Run on purpose, not in the test suite::

    python benchmarks/outline_accuracy.py [--frames N] [--size S] [--worst K] [--results DIR]

W6 (benchmarks/workloads.py make_w6: the skinned, open, 20,000-triangle walker, 96 frames,
512 x 512 faces, 32 layers) is baked in-process as bench_workloads.py bakes it (preset mud, 1 cm
cells and layers, 32 layers, the stage's own parameters not read) twice, with ``outline``
``contour`` and with ``cells``, every collider pose the bake used recorded (``step``'s motions: each collider at
every frame and each of its sub-steps, still ones too).

At the end of each bake, in each layer k, the edge vertices (a carved face, opacity 0, and an
uncarved one among their four) are taken where the bake leaves them: the grid position plus the
outline's offset (cells: the grid position), in layer k's plane z_k (rest - k * spacing). The
oracle is the body's contour in that plane, from the mesh: every recorded pose's triangles are
cut by the plane (each triangle straddling it gives one 2-D segment), and

- ``d``: the distance from the vertex to the nearest segment of any pose (exact);
- ``d_union``: the distance to the boundary of the union of the poses' sections: the nearest
  point of a segment not inside another pose's section (even-odd rule on that pose's
  segments). For a vertex outside every section it equals ``d``; for one inside, the segments
  are sampled every 1/50 cell within 3 cells (beyond: reported as 3).

Distances are in cells (x / du, y / dv). For the worst vertices of the contour bake: the
offset (cells), whether an axis is at the 0.45-cell reach, the least share of rest area of the
fan triangles of its four faces (the no-fold rule holds each at 2 %), and whether ``d`` and
``d_union`` differ (the nearest boundary of one pose lies inside another's: the foot slid).
Writes ``benchmarks/results/outline_accuracy.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import workloads  # noqa: E402

from usd_layered_ground.baking import baker as baker_mod  # noqa: E402
from usd_layered_ground.baking.baker import Baker, BakeRequest  # noqa: E402
from usd_layered_ground.core import fixed  # noqa: E402
from usd_layered_ground.core.outline import LEAST_AREA, MOST, TRIS  # noqa: E402
from usd_layered_ground.params import ParamSources  # noqa: E402

RADIUS = 3.0  # cells: the union boundary is looked for this far from an inside vertex
SAMPLE = 0.02  # cells: the segments' sampling for the union boundary


def bake(inp: Path, out: Path, outline: str) -> tuple[Baker, list, float]:
    """Bake ``inp`` with ``outline``; the final baker and every pose its steps were given
    (each as (ground-frame points of the triangles reaching the ground's top, (T, 3, 3)))."""
    poses = []
    real = baker_mod.step
    top = {}

    def recording(state, face_heights, motions, *a, **kw):
        if "z" not in top:
            top["z"] = float(state.rest.max()) + 1e-9
        for m in motions:
            for _, posed in m.samples:
                gv = posed.ground_vertices
                if gv is None:
                    gv = fixed.affine(posed.shape.vertices, posed.to_ground)
                tri = gv[posed.shape.triangles]
                low = tri[:, :, 2].min(axis=1) <= top["z"]
                poses.append(tri[low])
        return real(state, face_heights, motions, *a, **kw)

    params = {"preset": "mud", "cell_size": workloads.CELL, "layer_spacing": workloads.CELL, "layer_count": 32,
              "outline": outline}  # W6's bake (workloads.child_bake), the outline added
    req = BakeRequest(str(inp), str(out), ParamSources(above=[("m", params)]), stage_params=False, overwrite=True)
    b = Baker(req)
    baker_mod.step = recording
    t0 = time.perf_counter()
    try:
        b.run()
    finally:
        baker_mod.step = real
    return b, poses, time.perf_counter() - t0


def sections(poses: list, z: float, du: float, dv: float) -> list[np.ndarray]:
    """Per pose, (M, 2, 2) segments (cells) where its triangles cross the plane z."""
    out = []
    for tri in poses:
        h = tri[:, :, 2] - z
        above = h >= 0
        n = above.sum(axis=1)
        cut = (n == 1) | (n == 2)
        t, hh, ab = tri[cut], h[cut], above[cut]
        pts = []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            cross = ab[:, a] != ab[:, b]
            s = hh[:, a] / np.where(cross, hh[:, a] - hh[:, b], 1.0)
            p = t[:, a, :2] + s[:, None] * (t[:, b, :2] - t[:, a, :2])
            pts.append((cross, p))
        # the two crossings, in edge order
        seg = np.zeros((len(t), 2, 2))
        k = np.zeros(len(t), dtype=int)
        for cross, p in pts:
            rows = np.flatnonzero(cross)
            seg[rows, np.minimum(k[rows], 1)] = p[rows]
            k[rows] += 1
        seg[:, :, 0] /= du
        seg[:, :, 1] /= dv
        out.append(seg)
    return out


def seg_distance(p: np.ndarray, seg: np.ndarray, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """(N,) distance from each point p (N, 2) to the nearest of ``seg`` (M, 2, 2), and that point (N, 2)."""
    best = np.full(len(p), np.inf)
    near = np.zeros((len(p), 2))
    if not len(seg):
        return best, near
    a, b = seg[:, 0], seg[:, 1]
    ab = b - a
    ll = np.maximum((ab * ab).sum(axis=1), 1e-30)
    for s in range(0, len(seg), chunk):
        A, AB, L = a[s:s + chunk], ab[s:s + chunk], ll[s:s + chunk]
        ap = p[:, None, :] - A[None]
        t = np.clip((ap * AB[None]).sum(axis=2) / L[None], 0.0, 1.0)
        q = A[None] + t[:, :, None] * AB[None]
        d = np.sqrt(((p[:, None, :] - q) ** 2).sum(axis=2))
        j = d.argmin(axis=1)
        dj = d[np.arange(len(p)), j]
        better = dj < best
        best[better] = dj[better]
        near[better] = q[np.arange(len(p)), j][better]
    return best, near


def inside(p: np.ndarray, seg: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(N,) bool — points p (N, 2) inside ``seg``'s closed curves, by the even-odd rule (a ray along +x)."""
    odd = np.zeros(len(p), dtype=bool)
    if not len(seg):
        return odd
    for s in range(0, len(seg), chunk):
        a, b = seg[s:s + chunk, 0], seg[s:s + chunk, 1]
        ya, yb = a[None, :, 1], b[None, :, 1]
        py = p[:, None, 1]
        straddle = (ya > py) != (yb > py)
        t = (py - ya) / np.where(yb != ya, yb - ya, 1.0)
        x = a[None, :, 0] + t * (b[None, :, 0] - a[None, :, 0])
        odd ^= (straddle & (x > p[:, None, 0])).sum(axis=1) % 2 == 1
    return odd


def union_distance(p: np.ndarray, secs: list[np.ndarray], d_any: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) distance to the boundary of the union of the sections (see the module), and (N,) bool
    whether each point is inside the union."""
    from scipy.spatial import cKDTree

    live = [s for s in secs if len(s)]
    box = [(s.min(axis=(0, 1)), s.max(axis=(0, 1))) for s in live]
    ins = np.zeros(len(p), dtype=bool)
    for s, (lo, hi) in zip(live, box):
        at = np.flatnonzero((p >= lo).all(axis=1) & (p <= hi).all(axis=1))
        ins[at] |= inside(p[at], s)
    out = d_any.copy()
    if not ins.any():
        return out, ins
    pin = p[ins]
    tree = cKDTree(pin)
    # boundary samples: points of each pose's segments near the inside vertices, not inside another pose
    cands = []
    for n, s in enumerate(live):
        mid = 0.5 * (s[:, 0] + s[:, 1])
        length = np.sqrt(((s[:, 1] - s[:, 0]) ** 2).sum(axis=1))
        d, _ = tree.query(mid, distance_upper_bound=RADIUS + 0.5 * length.max())
        keep = d <= RADIUS + 0.5 * length
        s, length = s[keep], length[keep]
        if not len(s):
            continue
        m = np.maximum(np.ceil(length / SAMPLE).astype(int), 1) + 1
        idx = np.repeat(np.arange(len(s)), m)
        start = np.repeat(np.cumsum(m) - m, m)
        frac = (np.arange(len(idx)) - start) / (m[idx] - 1)
        q = s[idx, 0] + frac[:, None] * (s[idx, 1] - s[idx, 0])
        covered = np.zeros(len(q), dtype=bool)
        for o, (other, (lo, hi)) in enumerate(zip(live, box)):
            if o == n:
                continue
            at = np.flatnonzero(~covered & (q >= lo).all(axis=1) & (q <= hi).all(axis=1))
            if len(at):
                covered[at] = inside(q[at], other)
        cands.append(q[~covered])
    q = np.concatenate(cands) if cands else np.zeros((0, 2))
    if not len(q):
        out[ins] = RADIUS
        return out, ins
    d, _ = cKDTree(q).query(pin, distance_upper_bound=RADIUS)
    out[ins] = np.minimum(d, RADIUS)
    return out, ins


def least_area(off: np.ndarray, g, k: int, vj: np.ndarray, vi: np.ndarray, ol) -> np.ndarray:
    """(N,) the least share of rest area of the fan triangles of each vertex's four faces."""
    worst = np.full(len(vj), np.inf)
    for dj, di in ((-1, -1), (-1, 0), (0, -1), (0, 0)):
        fj, fi = vj + dj, vi + di
        ok = (fj >= 0) & (fj < g.nv) & (fi >= 0) & (fi < g.nu)
        fj, fi = fj[ok], fi[ok]
        cj = np.stack([fj, fj, fj + 1, fj + 1], axis=1)
        ci = np.stack([fi, fi + 1, fi + 1, fi], axis=1)
        o = ol.get(np.full(cj.size, k), cj.ravel(), ci.ravel()) if ol is not None else np.zeros((cj.size, 3))
        px = (ci.ravel() + o[:, 0] / g.du).reshape(-1, 4)
        py = (cj.ravel() + o[:, 1] / g.dv).reshape(-1, 4)
        w = np.full(len(fj), np.inf)
        for a, b, c in TRIS:
            cross = (px[:, b] - px[:, a]) * (py[:, c] - py[:, a]) - (py[:, b] - py[:, a]) * (px[:, c] - px[:, a])
            w = np.minimum(w, cross)  # twice the area: its share of the rest area (half a cell)
        sub = worst[ok]
        worst[ok] = np.minimum(sub, w)
    return worst


def measure(b: Baker, poses: list, contour: bool) -> dict:
    st = b.state
    g = st.grid
    op = st.opacity
    rows = []
    for k in range(op.shape[0]):
        carved = op[k] == 0
        if not carved.any():
            continue
        nv, nu = carved.shape
        pc = np.zeros((nv + 2, nu + 2), dtype=bool)
        pu = np.zeros((nv + 2, nu + 2), dtype=bool)
        pc[1:-1, 1:-1] = carved
        pu[1:-1, 1:-1] = ~carved
        tc = (pc[:-1, :-1] | pc[:-1, 1:] | pc[1:, :-1] | pc[1:, 1:])
        tu = (pu[:-1, :-1] | pu[:-1, 1:] | pu[1:, :-1] | pu[1:, 1:])
        vj, vi = np.nonzero(tc & tu)
        off = st.outline.get(np.full(len(vj), k), vj, vi) if contour else np.zeros((len(vj), 3))
        x = (g.vertex_x[vi] + off[:, 0]) / g.du
        y = (g.vertex_y[vj] + off[:, 1]) / g.dv
        z = st.rest[vj, vi] - k * g.spacing
        d = np.zeros(len(vj))
        du_ = np.zeros(len(vj))
        ins = np.zeros(len(vj), dtype=bool)
        for zz in np.unique(z):
            sel = np.flatnonzero(z == zz)
            secs = sections(poses, float(zz), g.du, g.dv)
            allseg = np.concatenate([s for s in secs if len(s)] or [np.zeros((0, 2, 2))])
            p = np.stack([x[sel], y[sel]], axis=1)
            d[sel], _ = seg_distance(p, allseg)
            du_[sel], ins[sel] = union_distance(p, secs, d[sel])
        area = least_area(off, g, k, vj, vi, st.outline if contour else None)
        for n in range(len(vj)):
            rows.append((k, int(vj[n]), int(vi[n]), float(d[n]), float(du_[n]), bool(ins[n]),
                         float(off[n, 0] / g.du), float(off[n, 1] / g.dv), float(off[n, 2]), float(area[n])))
    return rows


def summary(v: np.ndarray) -> dict:
    if not len(v):
        return {"count": 0}
    return {"count": int(len(v)), "median": float(np.median(v)), "p98": float(np.percentile(v, 98)),
            "max": float(v.max()), "frac_gt_0.3": float((v > 0.3).mean()), "frac_gt_0.5": float((v > 0.5).mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=96)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--worst", type=int, default=15)
    ap.add_argument("--results", type=Path, default=HERE / "results")
    a = ap.parse_args()
    result = {"frames": a.frames, "size": a.size}
    with tempfile.TemporaryDirectory() as tmp:
        inp = Path(tmp) / "w6.usda"
        workloads.make_w6(inp, frames=a.frames, size=a.size)
        got = {}
        for mode in ("contour", "cells"):
            b, poses, secs = bake(inp, Path(tmp) / f"out_{mode}.usda", mode)
            t0 = time.perf_counter()
            rows = measure(b, poses, mode == "contour")
            got[mode] = (b, rows)
            arr = np.array([r[3] for r in rows])
            arru = np.array([r[4] for r in rows])
            result[mode] = {"bake_s": secs, "measure_s": time.perf_counter() - t0, "poses": len(poses),
                            "d": summary(arr), "d_union": summary(arru),
                            "inside_union": int(sum(r[5] for r in rows)),
                            "layers": sorted({r[0] for r in rows})}
            per = {}
            for k in result[mode]["layers"]:
                per[k] = summary(np.array([r[3] for r in rows if r[0] == k]))
            result[mode]["per_layer_d"] = per
            print(f"{mode}: bake {secs:.1f} s, {len(poses)} poses, measure {result[mode]['measure_s']:.1f} s", flush=True)
            for key in ("d", "d_union"):
                s = result[mode][key]
                print(f"  {key:8s} " + ", ".join(f"{n} {v:.3f}" if isinstance(v, float) else f"{n} {v}"
                                                 for n, v in s.items()))
            print(f"  inside the union: {result[mode]['inside_union']}", flush=True)
            for k, s in per.items():
                print(f"  layer {k}: " + ", ".join(f"{n} {v:.3f}" if isinstance(v, float) else f"{n} {v}"
                                                   for n, v in s.items()))
        same = np.array_equal(got["contour"][0].state.opacity, got["cells"][0].state.opacity)
        result["same_opacity"] = bool(same)
        print(f"opacity identical in both bakes: {same}", flush=True)
        rows = got["contour"][1]
        order = sorted(rows, key=lambda r: -r[3])[:a.worst]
        kinds = {"reach": 0, "fold": 0, "slid": 0, "untraced": 0, "none": 0}
        classed = []
        for r in rows:
            if r[3] <= 0.3:
                continue
            c = []
            if max(abs(r[6]), abs(r[7])) >= MOST - 1e-9:
                c.append("reach")
            if r[9] < 1.5 * LEAST_AREA:  # (the no-fold floor is 2 % of rest area: within half of it)
                c.append("fold")
            if r[4] > r[3] + 0.05:
                c.append("slid")
            if r[8] == 0:
                c.append("untraced")
            for n in c or ["none"]:
                kinds[n] += 1
            classed.append(c)
        result["over_0.3_kinds"] = kinds
        # the same over d_union > 0.3 (the union's boundary: a slid foot's inner edges count)
        ukinds = {"reach": 0, "fold": 0, "slid": 0, "untraced": 0, "none": 0}
        for r in rows:
            if r[4] <= 0.3:
                continue
            c = [n for n, hit in (("reach", max(abs(r[6]), abs(r[7])) >= MOST - 1e-9),
                                  ("fold", r[9] < 1.5 * LEAST_AREA), ("slid", r[4] > r[3] + 0.05),
                                  ("untraced", r[8] == 0)) if hit]
            for n in c or ["none"]:
                ukinds[n] += 1
        result["over_0.3_union_kinds"] = ukinds
        print(f"contour vertices beyond 0.3 cell of the union's boundary: {sum(1 for r in rows if r[4] > 0.3)};"
              f" by kind: {ukinds}", flush=True)
        print(f"contour vertices beyond 0.3 cell: {sum(1 for r in rows if r[3] > 0.3)}; by kind (a vertex may"
              f" be several): {kinds}")
        print("worst (layer, j, i): d, d_union, inside, offset cells (x, y), traced, least share of rest area", flush=True)
        result["worst"] = []
        for r in order:
            print(f"  ({r[0]}, {r[1]}, {r[2]}): {r[3]:.3f}, {r[4]:.3f}, {r[5]}, ({r[6]:+.3f}, {r[7]:+.3f}),"
                  f" {r[8]:.0f}, {r[9]:.3f}")
            result["worst"].append(dict(zip(("layer", "vj", "vi", "d", "d_union", "inside", "dx", "dy",
                                             "traced", "least_area_share"), r)))
    a.results.mkdir(exist_ok=True)
    (a.results / "outline_accuracy.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
