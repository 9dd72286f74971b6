"""Fuzzing the bake with hypothesis (issue 6).

Small grids in either up axis, one to three colliders (spheres, cubes,
capsules, cylinders and random convex meshes, moving, turning, deforming or
static) on random paths, random valid parameters from ``params.SPECS``'s
ranges and random frame ranges. Every bake must hold:

- all values finite;
- opacity in [0, 1], and carving never shrinks;
- ``holeIndices`` sorted, in range, and the faces of opacity 0;
- ``extent`` contains ``points``;
- displacement within [0, displacement_max x spacing];
- ``usdlayer validate`` finds nothing;
- two identical bakes diff equal, and so does a bake stopped at a random frame
  and resumed.

Profiles (tests/conftest.py): a plain run loads ``ci``, 30 examples;
``HYPOTHESIS_PROFILE=full`` runs 100 and ``long`` 1,000. Each failure the long profile found
is kept below as an explicit regression test.
"""

from __future__ import annotations

import math
import signal
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from hypothesis import event, given, note
from hypothesis import strategies as st
from pxr import Gf, Usd, UsdGeom

from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.errors import Interrupted
from usd_layered_ground.params import ParamSources
from samples import authoring as A
from usd_layered_ground.tools.validate import validate_file

from ..conftest import world_points
from ..helpers import assert_finite

#: float32 slack for comparisons against values computed in float64
EPS = 1e-4


@dataclass
class Collider:
    kind: str  #: Sphere, Cube, Capsule, Cylinder, Mesh
    size: float  #: radius or half-size, stage units
    keys: list  #: [(time, (x, y, h), (rx, ry, rz) degrees)]; empty: static at ``rest``
    rest: tuple = (0.0, 0.0, 0.0)
    axis: str = "Z"
    height: float = 0.0
    hull: np.ndarray | None = None  #: (N, 3) unit points of a convex mesh
    deform: float = 0.0  #: per-frame growth of a deforming mesh
    open: bool = False  #: drop one face of the mesh: an open shell
    scale: tuple = (1.0, 1.0, 1.0)  #: a (non-uniform) scale op


@dataclass
class Case:
    up: str
    start: int
    nu: int
    nv: int
    cell: float
    origin: tuple
    ground_h: float
    bumpy: float
    end: int
    frames: tuple | None
    params: dict
    colliders: list[Collider] = field(default_factory=list)
    stop_after: int = 1


PRESETS = ("mud", "snow", "sand")


@st.composite
def parameters(draw, cell: float) -> dict:
    """Valid values over the ranges params.SPECS documents; small layers and tiles."""
    rings = draw(st.integers(0, 5))
    # Mostly the thesis's kind of rise (small positive heights), sometimes anything allowed.
    height = st.one_of(st.floats(0, 1), st.floats(-10, 10))
    return {
        "preset": draw(st.sampled_from(PRESETS)),
        "cell_size": cell,
        "layer_count": draw(st.integers(1, 6)),
        "layer_spacing": cell * draw(st.floats(0.25, 2.0)),
        "tile_size": draw(st.integers(4, 16)),
        "ring_count": rings,
        "ring_heights": draw(st.lists(height, min_size=rings, max_size=rings)),
        "filter_sizes": draw(st.lists(st.integers(1, 32), min_size=rings, max_size=rings)),
        "displacement_scale": draw(st.one_of(st.floats(0.5, 10), st.floats(0, 100))),
        "displacement_max": draw(st.one_of(st.floats(0.5, 10), st.floats(0, 1000))),
        "ring_metric": draw(st.sampled_from(("grid", "euclidean"))),
        "blend_fraction": draw(st.floats(0, 1)),
        "downward_angle": draw(st.floats(0, 90)),
        "compression": draw(st.floats(0, 1)),
        "conserve": draw(st.booleans()),
        "max_substeps": draw(st.integers(1, 24)),
        "save_every": draw(st.integers(1, 10)),
    }


@st.composite
def colliders(draw, case: Case) -> Collider:
    c, p = case.cell, case.params
    kind = draw(st.sampled_from(("Sphere", "Cube", "Capsule", "Cylinder", "Mesh")))
    # Zero sizes for the implicit shapes; a mesh of zero size is refused, rightly.
    zero = (0.0, 0.5, 1.0) if kind != "Mesh" else (0.5, 1.0)
    size = c * draw(st.one_of(st.floats(0.4, 4.0), st.sampled_from(zero)))
    x0, y0 = case.origin
    deep = (p["layer_count"] + 1) * p["layer_spacing"] + size
    # Snapped paths put the collider exactly on face centres and vertices: ties.
    snap = draw(st.booleans())

    def place():
        x = draw(st.floats(x0 - size, x0 + case.nu * c + size))
        y = draw(st.floats(y0 - size, y0 + case.nv * c + size))
        h = case.ground_h + draw(st.one_of(st.floats(-deep, size + 2 * p["layer_spacing"]),
                                           st.floats(-size, size)))  # near the top layer, often
        if snap:
            x, y = x0 + round((x - x0) / (c / 2)) * c / 2, y0 + round((y - y0) / (c / 2)) * c / 2
            h = case.ground_h + round((h - case.ground_h) / (p["layer_spacing"] / 2)) * p["layer_spacing"] / 2
        return x, y, h

    turn = st.tuples(*[st.floats(-180, 180)] * 3) if draw(st.booleans()) else st.just((0.0, 0.0, 0.0))
    stroke = draw(st.sampled_from(("random", "downward", "lateral", "upward", "tunnel")))
    if stroke == "random":
        times = draw(st.lists(st.integers(case.start, case.end), max_size=4, unique=True))
        keys = sorted((t, place(), draw(turn)) for t in times)
    else:
        # The thesis's motion cases (IV.6), from a point on the ground to another.
        (xa, ya, _), (xb, yb, _) = place(), place()
        top, sink = case.ground_h, draw(st.floats(0.1, 1.5)) * size
        above, below = top + size + p["layer_spacing"], top - deep
        hs = {"downward": (above, top - sink), "lateral": (top - sink, top - sink),
              "upward": (below, above), "tunnel": (above, top - 2 * size - p["layer_spacing"], above)}[stroke]
        ts = np.linspace(case.start, case.end, len(hs))
        xs, ys = np.linspace(xa, xb, len(hs)), np.linspace(ya, yb, len(hs))
        if stroke == "downward":
            xs, ys = np.full(2, xa), np.full(2, ya)
        r = draw(turn)
        keys = sorted({int(round(t)): (int(round(t)), (float(x), float(y), float(h)), r)
                       for t, x, y, h in zip(ts, xs, ys, hs)}.values())
    col = Collider(kind, size, keys, rest=place())
    if draw(st.booleans()):
        col.scale = draw(st.tuples(*[st.floats(0.2, 3.0)] * 3))
    if kind in ("Capsule", "Cylinder"):
        col.axis = draw(st.sampled_from("XYZ"))
        col.height = c * draw(st.floats(0, 4))
    if kind == "Mesh":
        n = draw(st.integers(4, 10))
        col.hull = np.array(draw(st.lists(st.tuples(*[st.floats(-1, 1)] * 3), min_size=n, max_size=n)))
        col.deform = draw(st.sampled_from((0.0, 0.0, 0.1)))
        col.open = draw(st.integers(0, 4)) == 0
    return col


@st.composite
def cases(draw) -> Case:
    nu, nv = draw(st.integers(1, 20)), draw(st.integers(1, 20))
    cell = draw(st.floats(0.02, 0.2))
    start = draw(st.integers(-3, 2))
    end = start + draw(st.integers(1, 9))
    frames = None
    if draw(st.booleans()):
        a = draw(st.floats(start - 0.5, end))
        frames = (a, draw(st.floats(math.ceil(a), end + 0.5)))
    case = Case(up=draw(st.sampled_from("ZY")), start=start, nu=nu, nv=nv, cell=cell,
                origin=(draw(st.floats(-2, 2)), draw(st.floats(-2, 2))),
                ground_h=draw(st.floats(-1, 1)), bumpy=draw(st.sampled_from((0.0, 0.0, 0.3))),
                end=end, frames=frames, params=draw(parameters(cell)))
    case.colliders = [draw(colliders(case)) for _ in range(draw(st.integers(1, 3)))]
    first, last = (math.ceil(frames[0]), math.floor(frames[1])) if frames else (start, end)
    case.stop_after = draw(st.integers(1, last - first + 1))
    return case


# ----------------------------------------------------------------------
# Building the stage


def hull_mesh(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A convex mesh through random points (a tetrahedron when they are degenerate)."""
    import trimesh

    try:
        m = trimesh.convex.convex_hull(points)
        if len(m.faces) >= 4 and m.volume > 1e-3:
            return np.asarray(m.vertices), np.asarray(m.faces)
    except Exception:  # qhull refuses flat or repeated points
        pass
    return (np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]),
            np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]))


def write_stage(case: Case, path: Path) -> list[str]:
    st_ = A.new_stage(str(path), start=case.start, end=case.end, up=case.up)
    w, d = case.nu * case.cell, case.nv * case.cell
    cx, cy = case.origin[0] + w / 2, case.origin[1] + d / 2
    bump = (lambda x, y: case.bumpy * case.cell * math.sin(3 * x) * math.cos(2 * y)) if case.bumpy else None
    A.add_ground(st_, "/World/Ground", size=(w, d), center=(cx, cy), height=case.ground_h,
                 divisions=6 if bump else 1, heights=bump)
    paths = []
    for n, col in enumerate(case.colliders):
        path = f"/World/C{n}"
        if col.kind == "Sphere":
            prim = UsdGeom.Sphere.Define(st_, path)
            prim.CreateRadiusAttr(col.size)
        elif col.kind == "Cube":
            prim = UsdGeom.Cube.Define(st_, path)
            prim.CreateSizeAttr(2 * col.size)
        elif col.kind in ("Capsule", "Cylinder"):
            prim = (UsdGeom.Capsule if col.kind == "Capsule" else UsdGeom.Cylinder).Define(st_, path)
            prim.CreateRadiusAttr(col.size)
            prim.CreateHeightAttr(col.height)
            prim.CreateAxisAttr(col.axis)
        else:
            v, f = hull_mesh(col.hull)
            v = v * col.size
            if col.open:
                f = f[1:]
            if col.deform:
                prim = A.add_mesh(st_, path, v, f, points_by_time={
                    t: v * (1 + col.deform * (t - case.start)) for t in range(case.start, case.end + 1)})
            else:
                prim = A.add_mesh(st_, path, v, f)
        xf = UsdGeom.Xformable(prim)
        tr, rot = xf.AddTranslateOp(), xf.AddRotateXYZOp()
        if col.scale != (1.0, 1.0, 1.0):
            xf.AddScaleOp().Set(Gf.Vec3f(*col.scale))
        if col.keys:
            for t, p, r in col.keys:
                tr.Set(A.to_stage(st_, *p), t)
                rot.Set(Gf.Vec3f(*r), t)
        else:
            tr.Set(A.to_stage(st_, *col.rest))
        paths.append(path)
    st_.Save()
    return paths


# ----------------------------------------------------------------------
# Invariants


def check_invariants(out: Path, baker: Baker, case: Case) -> None:
    assert_finite(out)

    stage = Usd.Stage.Open(str(out))
    g, frames = baker.grid, baker.frames
    up = 2 if case.up == "Z" else 1
    cap = case.params["displacement_max"] * g.spacing
    # Opacity rises only by refill and settling (contract v5), each counted in the report:
    # per frame, the faces that turned opaque again are at most the voxels they restored.
    p = baker.params
    moves = p.refill > 0 or (p.settle_rate > 0 and p.repose_angle < 90)
    voxel = g.face_area * g.spacing
    allowed = {f.time: round((f.refilled_volume_new + f.settled_volume_new) / voxel) for f in baker.report.frames}
    rose = dict.fromkeys(frames, 0)
    for prim in stage.Traverse():
        if not (prim.IsA(UsdGeom.Mesh) and prim.GetPath().HasPrefix("/LayeredGround")):
            continue
        mesh = UsdGeom.Mesh(prim)
        k = int(prim.GetParent().GetName().split("_")[1])
        if prim.GetName().startswith("Cover_"):  # v7: the rest cover, at rest at every frame
            check_cover(mesh, baker, k, up, frames)
            continue
        r, c = (int(x) for x in prim.GetName().split("_")[1:])
        j0, j1, i0, i1 = g.tile_faces(r, c)
        nfaces = (j1 - j0) * (i1 - i0)
        opacity = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayOpacity")
        rest = baker.state.rest[j0:j1 + 1, i0:i1 + 1].ravel() - k * g.spacing
        before_op, before_holes = None, None
        for t in frames:
            op = np.asarray(opacity.Get(t), dtype=np.float64)
            holes = np.asarray(mesh.GetHoleIndicesAttr().Get(t), dtype=np.int64)
            assert op.shape == (nfaces,) and np.all((op >= 0) & (op <= 1)), f"{prim.GetPath()} opacity at {t}"
            assert np.all(np.diff(holes) > 0), f"{prim.GetPath()} holeIndices unsorted at {t}"
            assert holes.size == 0 or (holes[0] >= 0 and holes[-1] < nfaces)
            assert np.array_equal(holes, np.flatnonzero(op == 0)), f"{prim.GetPath()} holes != opacity 0 at {t}"
            if before_op is not None:
                if moves:
                    rose[t] += int(np.count_nonzero(op > before_op + 1e-7))
                else:
                    assert np.all(op <= before_op + 1e-7), f"{prim.GetPath()} uncarved at {t}"
                    assert set(before_holes.tolist()) <= set(holes.tolist())
            before_op, before_holes = op, holes
            pts = np.asarray(mesh.GetPointsAttr().Get(t), dtype=np.float64)
            ext = np.asarray(mesh.GetExtentAttr().Get(t), dtype=np.float64)
            slack = EPS * max(1.0, float(np.abs(pts).max()))
            assert np.all(pts >= ext[0] - slack) and np.all(pts <= ext[1] + slack), f"{prim.GetPath()} extent"
            rise = world_points(mesh, t)[:, up] - rest
            assert np.all(rise >= -slack) and np.all(rise <= cap + slack), \
                f"{prim.GetPath()} displacement {rise.min():g}..{rise.max():g} outside [0, {cap:g}] at {t}"
    for t, n in rose.items():  # (a resumed run reports its own frames only)
        assert t not in allowed or n <= allowed[t], f"{n} faces turned opaque again at {t}, but refill and settling restored {allowed[t]}"
    assert validate_file(out) == []


def check_cover(mesh: UsdGeom.Mesh, baker: Baker, k: int, up: int, frames) -> None:
    """A cover block is opaque and at its layer's rest heights at each of its grid vertices."""
    g = baker.grid
    opacity = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayOpacity").Get(frames[-1]))
    assert opacity.tolist() == [1.0], f"{mesh.GetPath()} is not opaque"
    for t in (frames[0], frames[-1]):
        w = world_points(mesh, t)
        x, y = (w[:, 0], w[:, 1]) if up == 2 else (w[:, 0], -w[:, 2])
        fi, fj = (x - g.x0) / g.du, (y - g.y0) / g.dv
        on = (np.abs(fi - np.round(fi)) < 1e-4) & (np.abs(fj - np.round(fj)) < 1e-4)
        j, i = np.round(fj[on]).astype(int), np.round(fi[on]).astype(int)
        rest = baker.state.rest[j, i] - k * g.spacing
        assert np.allclose(w[on, up], rest, rtol=0, atol=EPS * max(1.0, float(np.abs(w).max()))), \
            f"{mesh.GetPath()} is not at rest at {t}"


def bake(inp: Path, out: Path, case: Case, colliders: list[str], *, resume=False, stop_after=None):
    req = BakeRequest(str(inp), str(out), ParamSources(above=[("fuzz", dict(case.params))]),
                      stage_params=False, ground="/World/Ground",
                      colliders=colliders, frames=case.frames, overwrite=True, resume=resume)
    baker = Baker(req)

    def progress(done, total, t):
        if stop_after is not None and done == stop_after:
            baker.request_stop(signal.SIGTERM)

    try:
        baker.report = baker.run(progress)
    except Interrupted:
        assert stop_after is not None
        return None
    return baker


def run_case(case: Case, *, fuzzed: bool = True) -> None:
    if fuzzed:
        note(repr(case))
    # Colliders that never touch and open meshes are legal, and warned about:
    # record the warnings here rather than fill the test report with them.
    with tempfile.TemporaryDirectory() as d, warnings.catch_warnings(record=True):
        d = Path(d)
        inp = d / "in.usda"
        names = write_stage(case, inp)
        baker = bake(inp, d / "a.usdc", case, names)
        carved = int((baker.state.opacity == 0).sum())
        if fuzzed:
            event("carves the top layer" if (baker.state.opacity[0] == 0).any() else "leaves the top layer")
            event("carves" if carved else "carves nothing")
            event("displaces" if np.any(baker.state.displacement > 0) else "displaces nothing")
        check_invariants(d / "a.usdc", baker, case)
        bake(inp, d / "b.usdc", case, names)
        diff = diff_files(d / "a.usdc", d / "b.usdc", rtol=0, atol=0)
        assert diff.count == 0, "two identical bakes differ:\n" + "\n".join(diff.lines)
        # Stopped at a random frame, then resumed: the same file.
        if bake(inp, d / "c.usdc", case, names, stop_after=case.stop_after) is None:
            bake(inp, d / "c.usdc", case, names, resume=True)
        diff = diff_files(d / "a.usdc", d / "c.usdc", rtol=0, atol=0)
        assert diff.count == 0, "a resumed bake differs:\n" + "\n".join(diff.lines)


@given(cases())
def test_fuzzed_bakes_hold_every_invariant(case):
    run_case(case)


# ----------------------------------------------------------------------
# Regressions: failures the long profile found, each kept as a test.


def _sphere_on_one_face(**params) -> Case:
    p = {"preset": "mud", "cell_size": 0.125, "layer_count": 1, "layer_spacing": 0.125, "tile_size": 4, "ring_count": 0,
         "ring_heights": [], "filter_sizes": [], "displacement_scale": 0.0, "displacement_max": 0.0,
         "ring_metric": "grid", "blend_fraction": 0.0, "downward_angle": 0.0, "compression": 0.0,
         "conserve": False, "max_substeps": 1, "save_every": 1, **params}
    return Case(up="Z", start=0, nu=1, nv=1, cell=0.125, origin=(0.0, 0.0), ground_h=0.0, bumpy=0.0,
                end=1, frames=None, params=p, colliders=[Collider("Sphere", 0.125, [], rest=(0.0, 0.0, 0.0))],
                stop_after=1)


def test_regression_a_tile_of_one_carved_face_at_the_first_frame():
    """Long profile, first run: a 1 x 1-face tile carved at the first frame.
    The first frame shares identical arrays between tiles, keyed by their
    bytes; the opacity [0.0] and the holeIndices [0] of such a tile are the
    same four zero bytes, so holeIndices got a float array and USD refused it.
    The key now holds the array's type."""
    run_case(_sphere_on_one_face(), fuzzed=False)
    run_case(_sphere_on_one_face(layer_count=3), fuzzed=False)
