"""Write the sample shots in this folder: ``python samples/make_samples.py``.

Each is a Z-up, metre, 24 fps stage with a 2 m x 2 m ground at height 0 and
animated colliders; ``usdlayer bake samples/NAME.usda out.usdc`` bakes it.
The ground carries LayeredGroundAPI with the values that have a flag authored
at their defaults (the preset, layer count, cell size, spacing and tile size),
and each collider carries LayeredGroundColliderAPI. A bake needs no flags, and
bakes exactly what a bake with no schema and no flags did. Authored values sit
above ``--params``, so only values a flag can still override are authored;
the rest are left to the preset and ``--params`` (and read as the schema's
fallbacks in a DCC with the plugin).
"""

from __future__ import annotations

import math
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))  # this checkout's package, even when another is installed

import numpy as np  # noqa: E402
from pxr import Gf, Sdf, UsdGeom, Vt  # noqa: E402

from usd_layered_ground.params import merge  # noqa: E402
from samples import authoring as A  # noqa: E402
from usd_layered_ground.usd.parameters import author_collider_api, author_ground_params  # noqa: E402

R = 0.25  # ball radius, metres
#: The parameters authored on each ground: those with a command-line flag.
AUTHORED = ("preset", "layer_count", "cell_size", "layer_spacing", "tile_size")


#: What ASCII .usda holds well (usd-validation-nvidia's UsdAsciiPerformanceChecker fails a
#: .usda attribute with more time samples, or an array value of more elements): past either,
#: an attribute goes to the sample's crate cache (:func:`_save`).
ASCII_SAMPLES, ASCII_ELEMENTS = 4, 64


def _cache_path(path: str) -> str:
    """The crate cache a sample sublayers: caches/NAME.usdc beside it."""
    return os.path.join(os.path.dirname(os.path.abspath(path)), "caches",
                        os.path.splitext(os.path.basename(path))[0] + ".usdc")


def _stage(name: str, end: int, *, path: str | None = None, size=(2.0, 2.0), fps: float = 24.0,
           divisions: int = 1):
    """A new sample stage; its ground has ``divisions`` quads a side (one unless a primvar
    is painted over it)."""
    path = path or os.path.join(HERE, f"{name}.usda")
    for old in (path, _cache_path(path)):
        if os.path.exists(old):
            os.remove(old)
    stage = A.new_stage(path, up="Z", start=1, end=end, fps=fps)
    ground = A.add_ground(stage, "/World/Ground", size=size, divisions=divisions)
    # authored normals: a viewer need not guess them (usd-validation-nvidia's NormalsExistChecker)
    ground.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 1)] * divisions ** 2))
    ground.SetNormalsInterpolation(UsdGeom.Tokens.uniform)
    defaults = merge().values()
    author_ground_params(ground.GetPrim(), {k: defaults[k] for k in AUTHORED})
    return stage


def _heavy(layer: Sdf.Layer, spec: Sdf.AttributeSpec) -> bool:
    """Whether the attribute ``spec`` of ``layer`` is past ASCII_SAMPLES or ASCII_ELEMENTS."""
    if layer.GetNumTimeSamplesForPath(spec.path) > ASCII_SAMPLES:
        return True
    if not spec.typeName.isArray:
        return False
    values = [spec.default] if spec.HasDefaultValue() else []
    values += [layer.QueryTimeSample(spec.path, t) for t in layer.ListTimeSamplesForPath(spec.path)]
    return any(v is not None and len(v) > ASCII_ELEMENTS for v in values)


def _save(stage, colliders: list[str]) -> None:
    """Apply the collider API and save. The attributes too heavy for ASCII (a long array,
    many time samples) move to the sample's crate cache, which the .usda sublayers: the
    shot stays readable text and reads fast (the same stage composes either way)."""
    for path in colliders:
        author_collider_api(stage.GetPrimAtPath(path))
    root = stage.GetRootLayer()
    heavy = []

    def visit(path):
        spec = root.GetPropertyAtPath(path) if path.IsPropertyPath() else None
        if isinstance(spec, Sdf.AttributeSpec) and _heavy(root, spec):
            heavy.append(path)
    root.Traverse(Sdf.Path.absoluteRootPath, visit)
    if heavy:
        cache = Sdf.Layer.CreateNew(_cache_path(root.realPath))
        for p in sorted(heavy):
            Sdf.CreatePrimInLayer(cache, p.GetPrimPath())
            Sdf.CopySpec(root, p, cache, p)
            owner = root.GetPrimAtPath(p.GetPrimPath())
            owner.RemoveProperty(owner.properties[p.name])
        cache.Save()
        root.subLayerPaths.append(os.path.relpath(cache.realPath, os.path.dirname(root.realPath)).replace(os.sep, "/"))
    stage.Save()


def _drop(x, y):
    """The fall of ball_drop: from 0.6 m at frame 1, gathering speed (z = 0.6 + (R / 2 - 0.6) u^2,
    u = (t - 1) / 19), to rest half its radius in at frame 20. Keyed at four frames, linear
    between (ASCII_SAMPLES): 1; 17, the last clear of the ground; 18, the first in it; 20."""
    def z(t):
        return 0.6 + (R / 2 - 0.6) * min(1.0, (t - 1) / 19) ** 2
    return [(t, (x, y, z(t))) for t in (1, 17, 18, 20)]


def ball_drop():
    """Thesis Figs. 10, 27, 37-39: a ball falls in, sinks half its radius, stops."""
    st = _stage("ball_drop", 36)
    A.add_sphere(st, "/World/Ball", R, _drop(0.0, 0.0))
    _save(st, ["/World/Ball"])


def ball_drop_high_rim():
    """ball_drop with a high rim (displacementScale 4, displacementMax 8 spacings) set in one
    64-face tile (tileSize 64, the ball at its centre), refined 4x where it stretches
    (refine 4; bake with --refine 1 for the carving grid alone)."""
    st = _stage("ball_drop_high_rim", 36)
    author_ground_params(st.GetPrimAtPath("/World/Ground"), {"tile_size": 64, "displacement_scale": 4.0,
                                                              "displacement_max": 8.0, "refine": 4})
    A.add_sphere(st, "/World/Ball", R, _drop(0.5, 0.5))
    _save(st, ["/World/Ball"])


def ball_angle():
    """Figs. 40-42: the ball enters at an angle from above and moves forward."""
    st = _stage("ball_angle", 36)
    keys = [(t, (-0.6 + 0.6 * (t - 1) / 35, 0.0, 0.45 - 0.35 * (t - 1) / 35)) for t in (1, 36)]  # linear
    A.add_sphere(st, "/World/Ball", R, keys)
    _save(st, ["/World/Ball"])


def ball_slide():
    """Figs. 43-45: the ball, half sunk, slides sideways and leaves a rimmed trail."""
    st = _stage("ball_slide", 48)
    keys = [(t, (-0.6 + 1.2 * (t - 1) / 47, 0.0, R / 2)) for t in (1, 48)]  # linear
    A.add_sphere(st, "/World/Ball", R, keys)
    _save(st, ["/World/Ball"])


def rim_ramp():
    """A keyed parameter: the ball slides as in ball_slide while the rim it
    pushes up is keyed from nothing to twice the mud's (displacementScale 0 at
    frame 1, 4 at frame 48), so the trail's rim grows along the path."""
    st = _stage("rim_ramp", 48)
    keys = [(t, (-0.7 + 1.4 * (t - 1) / 47, 0.0, R / 2)) for t in (1, 48)]  # linear
    A.add_sphere(st, "/World/Ball", R, keys)
    attr = st.GetPrimAtPath("/World/Ground").CreateAttribute("layeredGround:displacementScale",
                                                            Sdf.ValueTypeNames.Float, False,
                                                            Sdf.VariabilityVarying)
    attr.Set(0.0, 1)
    attr.Set(4.0, 48)
    _save(st, ["/World/Ball"])


def hill_roll():
    """A height-field rest surface: the ground's rest heights come from
    ``hill.exr`` beside the stage (a 65 x 65 float image of a 12 cm hill,
    vertex-registered over the ground), and a ball rolls over its crest."""
    import OpenImageIO as oiio

    n = 65
    u = np.linspace(-1.0, 1.0, n)
    xx, yy = np.meshgrid(u, u)
    hill = (0.12 * np.exp(-(xx ** 2 + (yy * 1.4) ** 2) / 0.3)).astype(np.float32)
    image = os.path.join(HERE, "hill.exr")
    spec = oiio.ImageSpec(n, n, 1, oiio.FLOAT)
    out = oiio.ImageOutput.create(image)
    out.open(image, spec)
    out.write_image(hill[::-1].copy())  # image row 0 is the ground's +y edge
    out.close()
    st = _stage("hill_roll", 48)
    ground = st.GetPrimAtPath("/World/Ground")
    author_ground_params(ground, {"rest_surface": "heightField", "rest_height_field": "hill.exr"})
    path = [(t, (-0.7 + 1.4 * (t - 1) / 47, 0.0)) for t in range(1, 49)]
    top = lambda x, y: 0.12 * math.exp(-(x ** 2 + (y * 1.4) ** 2) / 0.3)  # noqa: E731
    keys = [(t, (x, y, top(x, y) + R * 0.3)) for t, (x, y) in path]  # half its radius in
    A.add_sphere(st, "/World/Ball", R * 0.6, keys)
    _save(st, ["/World/Ball"])


def double_step():
    """Refill on revisit (refill 0.6 on the ground): a ball presses a footprint and
    lifts out; a second presses beside it, overlapping it, and the mud it pushes
    up runs back into the first footprint."""
    st = _stage("double_step", 40)
    author_ground_params(st.GetPrimAtPath("/World/Ground"), {"refill": 0.6})
    A.add_sphere(st, "/World/StepA", R * 0.8, [(1, (-0.15, 0.0, 0.6)), (8, (-0.15, 0.0, R * 0.35)),
                                                (12, (-0.15, 0.0, R * 0.35)), (18, (-0.15, 0.0, 1.2))])
    A.add_sphere(st, "/World/StepB", R * 0.8, [(20, (0.15, 0.0, 0.6)),  # waits above until frame 20
                                                (28, (0.15, 0.0, R * 0.35)), (32, (0.15, 0.0, R * 0.35)),
                                                (40, (0.15, 0.0, 1.2))])
    _save(st, ["/World/StepA", "/World/StepB"])


def sand_burrow():
    """Settling in sand (the sand preset: reposeAngle 34, settleRate 12): a ball
    burrows in, along under the surface and out; the tunnel's roof drops behind
    it and the entry hole slumps to the angle of repose."""
    st = _stage("sand_burrow", 72)
    author_ground_params(st.GetPrimAtPath("/World/Ground"), {"preset": "sand"})
    # linear between keys; out of the sand by frame 51, then on along its way out
    pts = [(1, (-0.7, 0.0, 0.2)), (16, (-0.45, 0.0, -0.1)), (44, (0.35, 0.0, -0.1)), (56, (0.6, 0.0, 0.25))]
    away = tuple(a + (b - a) * (72 - 44) / (56 - 44) for a, b in zip(pts[2][1], pts[3][1]))
    A.add_sphere(st, "/World/Ball", R * 0.32, pts[:3] + [(72, away)])
    _save(st, ["/World/Ball"])


def ball_surface():
    """Figs. 46-48: the ball rises from below, bulges the top, then breaks through."""
    st = _stage("ball_surface", 40)
    keys = [(t, (0.0, 0.0, -0.75 + 0.95 * (t - 1) / 39)) for t in (1, 40)]  # linear
    A.add_sphere(st, "/World/Ball", R * 0.8, keys)
    _save(st, ["/World/Ball"])


def ball_tunnel():
    """Figs. 49-50: down, along under the surface, and up again."""
    st = _stage("ball_tunnel", 72)
    # The default stack is 16 layers of 1/128 of the ground: 0.25 m deep.
    keys = [(1, (-0.7, 0.0, 0.2)), (18, (-0.45, 0.0, -0.12)), (54, (0.45, 0.0, -0.12)),
            (72, (0.7, 0.0, 0.2))]  # linear between
    A.add_sphere(st, "/World/Ball", R * 0.32, keys)
    _save(st, ["/World/Ball"])


def xing():
    """The thesis's Chapter V short: an inchworm slides along, digs under a twig
    and surfaces on the other side. The worm is a chain of spheres under one
    animated Xform (its head's path); each segment follows the head's path a
    few frames behind and bobs in turn, inching forward."""
    st = _stage("xing", 96)
    twig = UsdGeom.Cylinder.Define(st, "/World/Twig")
    twig.CreateRadiusAttr(0.035)
    twig.CreateHeightAttr(1.6)
    twig.CreateAxisAttr("Y")
    twig.AddTranslateOp().Set(Gf.Vec3d(0.1, 0.0, 0.025))  # resting, pressed a little in
    worm = UsdGeom.Xform.Define(st, "/World/Worm")
    op = worm.AddTranslateOp()
    lag = 5  # frames between one segment and the next along the path

    def path(t):  # the head: along the surface, then under the twig and up again
        x = -0.75 + 1.45 * (t - 1) / 95
        depth = 0.0
        if 26 <= t <= 70:
            depth = 0.2 * math.sin(math.pi * (t - 26) / 44)
        return np.array([x, 0.0, 0.03 - depth])

    for t in range(1, 97):
        op.Set(Gf.Vec3d(*path(t).tolist()), t)
    for s in range(5):
        seg = UsdGeom.Sphere.Define(st, f"/World/Worm/Segment_{s}")
        seg.CreateRadiusAttr(0.045)
        seg.CreateExtentAttr([Gf.Vec3f(-0.045), Gf.Vec3f(0.045)])
        sop = seg.AddTranslateOp()
        for t in range(1, 97):
            bob = 0.02 * max(0.0, math.sin(2 * math.pi * (t / 16.0) - s * 0.9))
            local = path(t - lag * s) - path(t) + np.array([0.0, 0.0, bob])
            sop.Set(Gf.Vec3d(*local.tolist()), t)
    _save(st, ["/World/Twig"] + [f"/World/Worm/Segment_{s}" for s in range(5)])


#: The edited frame of ball_revisit: the first ball has left, the second has not come yet.
REVISIT_EDIT = 18
REVISIT_PRESS = (-0.25, 0.0)  # where the first ball presses in


def make_revisit(path: str, *, frames: int = 48) -> None:
    """A ball presses into the ground and lifts out again; a second ball, half sunk,
    later rolls across the footprint. ``frames`` scales the timing."""
    st = _stage("ball_revisit", frames, path=path)
    f = frames / 48
    x, y = REVISIT_PRESS
    A.add_sphere(st, "/World/Press", R, [(1, (x, y, 0.6)), (round(10 * f), (x, y, R - 0.05)),
                                        (round(13 * f), (x, y, R - 0.05)), (round(17 * f), (x, y, 1.0))])
    A.add_sphere(st, "/World/Roller", R, [(1, (-0.95, 0.05, 1.0)), (round(20 * f), (-0.95, 0.05, 1.0)),
                                         (round(24 * f), (-0.95, 0.05, R / 2)), (frames, (0.45, 0.05, R / 2))])
    _save(st, ["/World/Press", "/World/Roller"])


def ball_revisit():
    """Editing a baked frame: the first ball's footprint is filled at frame 18
    (ball_revisit_edits.usda, over the bake ball_revisit.usdc), and the second ball
    carves it again as it rolls over it."""
    import tempfile

    from usd_layered_ground.baking.baker import BakeRequest, bake

    shot = os.path.join(HERE, "ball_revisit.usda")
    make_revisit(shot)
    with tempfile.TemporaryDirectory() as d:  # the bake the edits were made over
        out = os.path.join(d, "ball_revisit.usdc")
        bake(BakeRequest(shot, out))
        A.fill_edits(out, os.path.join(HERE, "ball_revisit_edits.usda"), REVISIT_EDIT,
                     REVISIT_PRESS, 0.3, sublayer="ball_revisit.usdc")


# -- the walker: a biped of its own, skinned with UsdSkel --------------------------------------

#: The walker's joints, parent before child; left is +y (it faces +x).
JOINTS = ("Hips", "Hips/Spine", "Hips/Spine/Head") + tuple(
    f"Hips/{s}UpLeg" + tail for s in ("Left", "Right")
    for tail in ("", f"/{s}Leg", f"/{s}Leg/{s}Foot", f"/{s}Leg/{s}Foot/{s}Toe"))
HIPS, SPINE, HEAD = 0, 1, 2
LEGS = {1: (3, 4, 5, 6), -1: (7, 8, 9, 10)}  # side -> up leg, leg, foot, toe
#: Proportions, in heights: thigh and shin, ankle above the sole, hip joints
#: either side of the middle, foot length (a quarter of it behind the ankle),
#: the ball of the foot ahead of the ankle.
THIGH, SHIN, ANKLE, HIP_SIDE, FOOT, BALL = 0.24, 0.24, 0.045, 0.06, 0.16, 0.08
HIP = THIGH + SHIN + ANKLE
#: The walk, as fractions of a cycle from heel strike: foot flat, heel off, toe off.
FLAT, HEEL_OFF, TOE_OFF = 0.1, 0.4, 0.62
MID_STANCE = 0.25  # the ankle is under the hip joint here
TOES_UP, HEEL_UP = math.radians(20), math.radians(40)


def _ring(c, rx, ry, around):
    """Points around a vertical axis through ``c``, counterclockwise about +z: (around, 3)."""
    th = 2 * np.pi * np.arange(around) / around
    return c + np.stack([rx * np.cos(th), ry * np.sin(th), np.zeros(around)], -1)


def _vertical(pieces, zs, centre_xy, rx, ry, around, infl, *, caps=(False, False), skip=None, low=None):
    """A tube of rings at heights ``zs`` (radii rx(z), ry(z)) around a vertical axis."""
    ring = np.concatenate([_ring(np.array([*centre_xy, z]), rx(z), ry(z), around) for z in zs])
    faces = [A.tube_faces(len(zs), around, skip=skip)]
    extra = []
    for end, (cap, z, forward) in enumerate(((caps[0], zs[0], False), (caps[1], zs[-1], True))):
        if cap:
            z_c = low if (end == 0 and low is not None) else z
            extra.append([*centre_xy, z_c])
            faces.append(A.cap_faces(0 if end == 0 else len(zs) - 1, around,
                                     len(ring) + len(extra) - 1, outward_is_forward=forward))
    pts = np.concatenate([ring, np.array(extra).reshape(-1, 3)])
    pieces.add(pts, np.concatenate(faces), infl(pts))


def _body(h: float, triangles: int, closed: bool):
    """The body in the bind pose, skeleton space: points, triangles and two
    influences a point. Open unless ``closed``: the trouser legs are tubes open
    at both ends (cuffs at the ankles), the torso is open at the neck and has a
    hole in its back, the belt is an open band; the head, eyes, shoes and belt
    are shells of their own. ``closed`` caps every one of those openings."""
    def build(a, closed=closed):
        P = A.Pieces()
        hip = HIP * h
        # torso: bottom capped below the hips, open at the neck
        zs = np.linspace(hip - 0.06 * h, 0.82 * h, max(4, round(0.36 / (2 * np.pi * 0.09 / a))) + 1)
        knots = np.array([0.465, 0.62, 0.72, 0.80, 0.82]) * h
        rx = lambda z: np.interp(z, knots, np.array([0.07, 0.06, 0.075, 0.05, 0.035]) * h)  # noqa: E731
        ry = lambda z: np.interp(z, knots, np.array([0.11, 0.095, 0.115, 0.08, 0.035]) * h)  # noqa: E731
        hole_ring = len(zs) * 2 // 3
        hole = None if closed else (lambda i, j: (abs(i - hole_ring + 0.5) < 1) & (abs(j - a // 2 + 0.5) < 1))

        def torso_w(p):
            u = np.clip((p[:, 2] - hip - 0.06 * h) / (0.12 * h), 0, 1)
            return np.stack([np.full(len(p), SPINE), np.full(len(p), HIPS), u], -1)
        _vertical(P, zs, (0, 0), rx, ry, a, torso_w, caps=(True, closed), skip=hole, low=hip - 0.08 * h)
        # belt: a band around the hips
        zb = np.array([hip - 0.01 * h, hip + 0.025 * h])
        _vertical(P, zb, (0, 0), lambda z: 1.08 * rx(z), lambda z: 1.08 * ry(z), a,
                  lambda p: np.tile([HIPS, HIPS, 1.0], (len(p), 1)), caps=(closed, closed))
        al = max(6, round(0.6 * a))
        knee = (HIP - THIGH) * h
        for side, (up, low, foot, toe) in LEGS.items():
            # a trouser leg from the ankle cuff up into the torso
            zs = np.linspace(ANKLE * h + 0.015 * h, hip + 0.02 * h,
                             max(4, round(0.48 / (2 * np.pi * 0.045 / al))) + 1)
            r = lambda z: np.interp(z, np.array([ANKLE + 0.015, HIP - THIGH, HIP + 0.02]) * h,  # noqa: E731
                                  np.array([0.03, 0.038, 0.058]) * h)

            def leg_w(p, up=up, low=low):
                z = p[:, 2]
                w_low = np.clip((knee + 0.03 * h - z) / (0.06 * h), 0, 1)
                w_up = 1 - 0.5 * np.clip((z - hip + 0.04 * h) / (0.06 * h), 0, 1)
                below = z < knee + 0.03 * h
                return np.stack([np.where(below, low, up), np.where(below, up, HIPS),
                                 np.where(below, w_low, w_up)], -1)
            _vertical(P, zs, (0, side * HIP_SIDE * h), r, r, al, leg_w, caps=(closed, closed))
            # a shoe along x, heel to toe, its sole flat at z = 0, open at the ankle
            n = max(5, round(FOOT / (2 * np.pi * 0.03 / al))) + 1
            xs = np.linspace(-0.25 * FOOT, 0.75 * FOOT, n) * h
            u = np.linspace(0, 1, n)
            shrink = np.maximum(0.25, np.sin(np.pi * u) ** 0.35)
            top = h * np.interp(xs / h / FOOT, [-0.25, 0.0, 0.3, 0.75], [0.07, 0.075, 0.045, 0.035])
            th = 2 * np.pi * np.arange(al) / al
            cs, sn = np.cos(th), np.sin(th)
            cs, sn = np.sign(cs) * np.abs(cs) ** 0.5, np.sign(sn) * np.abs(sn) ** 0.5
            # the print of a shoe: a heel, a narrower waist, a wide ball and toe
            half = 0.04 * h * np.interp(xs / h / FOOT, [-0.25, 0.0, 0.2, 0.45, 0.75], [0.8, 0.8, 0.65, 1.0, 0.8])
            ring = []
            for x, sk, t, wy in zip(xs, shrink, top, half):
                z = np.maximum(0.4 * t + sk * 0.6 * t * sn, 0.0)
                ring.append(np.stack([np.full(al, x), side * HIP_SIDE * h + sk * wy * cs, z], -1))
            ring = np.concatenate(ring)
            collar = None if closed else (lambda i, j: (xs[i] >= -0.02 * h) & (xs[i] <= 0.03 * h) & (sn[j] > 0.8))
            ends = np.array([ring[:al].mean(0), ring[-al:].mean(0)])
            faces = np.concatenate([A.tube_faces(n, al, skip=collar),
                                    A.cap_faces(0, al, len(ring), outward_is_forward=False),
                                    A.cap_faces(n - 1, al, len(ring) + 1, outward_is_forward=True)])
            pts = np.concatenate([ring, ends])
            w_toe = np.clip((pts[:, 0] - BALL * h + 0.015 * h) / (0.03 * h), 0, 1)
            P.add(pts, faces, np.stack([np.full(len(pts), toe), np.full(len(pts), foot), w_toe], -1))
        # head and eyes: shells of their own
        ah = max(8, round(0.8 * a))
        for c, r, n_a, rows in (((0, 0, 0.905), (0.07, 0.062, 0.09), ah, max(6, ah // 2)),
                                ((0.06, 0.024, 0.93), (0.012,) * 3, 8, 6),
                                ((0.06, -0.024, 0.93), (0.012,) * 3, 8, 6)):
            pts, faces = A.ellipsoid(np.array(c) * h, np.array(r) * h, n_a, rows)
            P.add(pts, faces, np.tile([HEAD, HEAD, 1.0], (len(pts), 1)))
        return P.arrays()

    # the count grows as the square of the segments around: guess, then look either side
    # (of the open body: the closed one is the same body, its openings capped)
    guess = max(6, round(20 * math.sqrt(triangles / len(build(20, False)[1]))))
    best = min(range(max(6, guess - 3), guess + 4), key=lambda a: abs(len(build(a, False)[1]) - triangles))
    return build(best)


def _rot_y(v, b):
    c, s = math.cos(b), math.sin(b)
    return np.array([v[0] * c + v[2] * s, v[1], -v[0] * s + v[2] * c])


def _foot(q, lead, h, speed, period, sink):
    """The ankle, foot pitch and toe pitch at cycle position ``q``, for a foot
    whose cycle leads the hips' by ``lead`` (plant k = floor(q) from heel strike). The heel strikes toes up and the
    foot rolls down about the heel, lies flat (its sole ``sink`` under the
    ground), rolls up about the ball with the toes flat, and swings to the
    next plant. Pitch is about +y: positive lifts the heel."""
    k = math.floor(q)
    phase = q - k

    def stance(k, phase):
        flat = np.array([speed * (k + MID_STANCE - lead) * period, 0.0, (ANKLE * h) - sink])
        heel, ball = np.array([-0.2 * FOOT * h, 0, -ANKLE * h]), np.array([BALL * h, 0, -ANKLE * h])
        if phase < FLAT:
            b = -TOES_UP * (1 - _smooth(phase / FLAT))
            return flat + heel - _rot_y(heel, b), b, 0.0
        if phase < HEEL_OFF:
            return flat, 0.0, 0.0
        b = HEEL_UP * _smooth(min(1.0, (phase - HEEL_OFF) / (TOE_OFF - HEEL_OFF)))
        return flat + ball - _rot_y(ball, b), b, -b

    if phase < TOE_OFF:
        return stance(k, phase)
    (a0, b0, t0), (a1, b1, _) = stance(k, TOE_OFF), stance(k + 1, 0.0)
    u = (phase - TOE_OFF) / (1 - TOE_OFF)
    ankle = a0 + (a1 - a0) * _smooth(u) + np.array([0, 0, 0.07 * h * math.sin(math.pi * u)])
    return ankle, b0 + (b1 - b0) * _smooth(u), t0 * (1 - _smooth(min(1.0, u / 0.4)))


def _smooth(u):
    return u * u * (3 - 2 * u)


def _walk_pose(t, h, speed, period, sink):
    """Joint-local translations (J, 3) and rotations (J, 4) at time ``t`` seconds."""
    bind = _bind(h)
    local = np.array([bind[k] - (bind[JOINTS.index(j.rpartition("/")[0])] if "/" in j else 0)
                      for k, j in enumerate(JOINTS)])
    q = t / period
    # the hips ride highest over the planted ankle, lowest as the weight changes feet
    leg = (THIGH + SHIN) * h
    bob = math.cos(4 * math.pi * (q - MID_STANCE))
    hips = np.array([speed * t, 0.0, ANKLE * h - sink + (0.955 + 0.02 * bob) * leg])
    local[HIPS] = hips
    quats = np.tile([1.0, 0, 0, 0], (len(JOINTS), 1))
    twist = math.radians(4) * math.sin(2 * math.pi * q)
    quats[SPINE] = [math.cos(twist / 2), 0, 0, math.sin(twist / 2)]
    quats[HEAD] = [math.cos(twist / 2), 0, 0, -math.sin(twist / 2)]
    for side, (up, low, foot, toe) in LEGS.items():
        lead = 0.0 if side == 1 else 0.5
        ankle, pitch, toe_pitch = _foot(q + lead, lead, h, speed, period, sink)
        d = ankle[[0, 2]] - hips[[0, 2]]
        dist = math.hypot(*d)
        if dist >= (THIGH + SHIN) * h:
            raise ValueError(f"the walk asks the leg to reach {dist:.3f} at t={t:.3f}: shorten the stride")
        bend = math.acos((THIGH ** 2 * h * h + dist * dist - SHIN ** 2 * h * h) / (2 * THIGH * h * dist))
        thigh = math.atan2(-d[0], -d[1]) - bend  # about +y: (0, 0, -1) turns to (-sin, 0, -cos)
        knee = hips[[0, 2]] + THIGH * h * np.array([-math.sin(thigh), -math.cos(thigh)])
        e = ankle[[0, 2]] - knee
        shin = math.atan2(-e[0], -e[1])
        for j, angle in ((up, thigh), (low, shin - thigh), (foot, pitch - shin), (toe, toe_pitch)):
            quats[j] = [math.cos(angle / 2), 0, math.sin(angle / 2), 0]
    return local, quats


def _bind(h):
    pts = {"Hips": (0, 0, HIP), "Spine": (0, 0, HIP + 0.12), "Head": (0, 0, 0.82)}
    for side, s in ((1, "Left"), (-1, "Right")):
        y = side * HIP_SIDE
        pts.update({f"{s}UpLeg": (0, y, HIP), f"{s}Leg": (0, y, HIP - THIGH), f"{s}Foot": (0, y, ANKLE),
                    f"{s}Toe": (BALL, y, 0)})
    return np.array([pts[j.rpartition("/")[2]] for j in JOINTS], dtype=np.float64) * h


def make_walk(path: str, *, triangles: int = 1500, height: float = 1.0, speed: float = 0.5,
              frames: int = 60, fps: float = 24.0, ground=(2.0, 1.0), sink: float = 0.03,
              stride: float | None = None, closed: bool = False, divisions: int = 1,
              softness=None) -> dict:
    """Write a stage of a biped ``height`` tall walking along +x at ``speed`` (m/s)
    with root motion across a flat ground of ``ground`` (x, y) metres, centred on
    it, its feet planting ``sink`` under the ground. ``stride`` (two steps) is
    0.7 heights unless given. The body is one mesh of about ``triangles``
    triangles, open (see :func:`_body`) unless ``closed``. The ground mesh has
    ``divisions`` quads a side and, given ``softness(x, y)``, that painted at its
    vertices (``primvars:layeredGround:softness``). Returns what was built."""
    from pxr import UsdSkel

    stride = stride or 0.7 * height
    period = stride / speed
    stage = _stage("walk", frames, path=path, size=tuple(ground), fps=fps, divisions=divisions)
    if softness is not None:
        A.paint_vertex_primvar(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Ground")), SOFTNESS, softness)
    root = UsdSkel.Root.Define(stage, "/World/Walker")
    span = speed * (frames - 1) / fps
    root.AddTranslateOp().Set(Gf.Vec3d(-span / 2, 0.0, 0.0))
    skel = A.add_skeleton(stage, "/World/Walker/Skeleton", JOINTS, _bind(height))
    anim = A.add_skel_animation(stage, "/World/Walker/Walk", JOINTS, [
        (f, *_walk_pose((f - 1) / fps, height, speed, period, sink)) for f in range(1, frames + 1)])
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    pts, faces, infl = _body(height, triangles, closed)
    # the points no face uses (the middle of each hole) are left out (usd-validation-nvidia's
    # UnusedMeshTopologyChecker); the faces and skin weights follow
    used = np.zeros(len(pts), dtype=bool)
    used[faces.ravel()] = True
    pts, infl, faces = pts[used], infl[used], (np.cumsum(used) - 1)[faces]
    # the mesh's own space has its origin at the hips: geomBindTransform puts it in place
    offset = np.array([0.0, 0.0, HIP * height])
    body = A.add_mesh(stage, "/World/Walker/Body", pts - offset, faces)
    body.CreateExtentAttr([Gf.Vec3f(*(pts - offset).min(0).tolist()), Gf.Vec3f(*(pts - offset).max(0).tolist())])
    body.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(_vertex_normals(pts, faces).astype(np.float32)))
    body.SetNormalsInterpolation(UsdGeom.Tokens.vertex)  # in the bind pose: UsdSkel skins them
    indices = infl[:, :2].astype(np.int32)
    weights = np.stack([infl[:, 2], 1 - infl[:, 2]], -1)
    A.bind_skinned_mesh(body, skel, indices, weights, Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(*offset.tolist())))
    _save(stage, ["/World/Walker/Body"])
    return {"triangles": len(faces), "points": len(pts), "period_s": period, "stride": stride}


def _vertex_normals(pts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals at the points: the sum of the (outward) normals of the triangles
    around each, weighted by their areas."""
    tri = pts[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = np.zeros_like(pts)
    for k in range(3):
        np.add.at(out, faces[:, k], n)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def walk():
    """A biped walks across mud: a line of footprints, heel strike to toe off."""
    make_walk(os.path.join(HERE, "walk.usda"))


# -- art direction (issue 28): painted softness, a collider's own rules, accumulation, a cart -----

#: The painted softness primvar of a ground mesh (read by the bake, not a parameter).
SOFTNESS = "layeredGround:softness"
#: road_crossing's road: a stripe across the walk, rigid (softness 0) for x in ROAD, its
#: shoulders (one ground quad either side) half soft, the rest of the ground mud (1).
ROAD, SHOULDER = (0.0, 0.7), 0.5


def _road_softness(x, y):
    lo, hi = ROAD
    if lo - 1e-6 <= x <= hi + 1e-6:
        return 0.0
    return SHOULDER if lo - 0.1 - 1e-6 <= x <= hi + 0.1 + 1e-6 else 1.0


def road_crossing():
    """Painted softness: walk's biped crosses a road painted on the ground
    (``primvars:layeredGround:softness``, vertex interpolation, on a ground of 20 x 20
    quads): 1 on the mud, 0 on the road (x from 0 to 0.7 m, across the path), 0.5 on its
    shoulders. Footprints up to the road, none on it, one beyond it."""
    make_walk(os.path.join(HERE, "road_crossing.usda"), frames=72, ground=(2.0, 2.0), divisions=20,
              softness=_road_softness)


def _collider_param(prim, name: str, type_name, value) -> None:
    """Author the rule parameter ``layeredGround:NAME`` on a collider (its own value)."""
    prim.CreateAttribute(f"layeredGround:{name}", type_name, False, Sdf.VariabilityVarying).Set(value)


#: two_weights: how deep both balls ride (a quarter of their radius), and the heavy one's rings.
WEIGHT_DEPTH = R / 4
HEAVY_RINGS = (0.15, 0.35, 0.25, 0.1, 0.05, 0.0, 0.0)


def two_weights():
    """A collider's own rule parameters: two balls drop in side by side and slide along
    at the same depth. The heavy one (y = -0.45) pushes up a high, wide rim
    (displacementScale 3, its own ringHeights, displacementMax 6), the light one
    (y = 0.45) hardly any (displacementScale 0.5, compression 0.5); the ground's values
    are the defaults."""
    st = _stage("two_weights", 48)
    z = R - WEIGHT_DEPTH
    for name, y in (("Heavy", -0.45), ("Light", 0.45)):
        A.add_sphere(st, f"/World/{name}", R, [(1, (-0.7, y, 0.5)), (12, (-0.5, y, z)), (48, (0.6, y, z))])
    heavy, light = st.GetPrimAtPath("/World/Heavy"), st.GetPrimAtPath("/World/Light")
    _collider_param(heavy, "displacementScale", Sdf.ValueTypeNames.Float, 3.0)
    _collider_param(heavy, "ringHeights", Sdf.ValueTypeNames.FloatArray, Vt.FloatArray(HEAVY_RINGS))
    _collider_param(heavy, "displacementMax", Sdf.ValueTypeNames.Float, 6.0)
    _collider_param(light, "displacementScale", Sdf.ValueTypeNames.Float, 0.5)
    _collider_param(light, "compression", Sdf.ValueTypeNames.Float, 0.5)
    _save(st, ["/World/Heavy", "/World/Light"])


#: snowfall's fresh matter, layer spacings a second: the trail is 8 layers deep (a ball of
#: radius R half sunk, R / 2 = 8 spacings of 1/64 m), and its last part, carved at frame 30,
#: fills in 8 / 2.5 = 3.2 s, by frame 107 of 120.
SNOW_RATE = 2.5


def snowfall():
    """Trails that fill back in (``layeredGround:accumulationRate`` 2.5 layer spacings a
    second on the ground): a ball, half sunk, slides from frame 1 to 30 and lifts out by
    frame 36; the snow fills its trail from the bottom up, the oldest part first, and by
    frame 120 the ground is level again."""
    st = _stage("snowfall", 120)
    A.add_sphere(st, "/World/Ball", R, [(1, (-0.6, 0.0, R / 2)), (30, (0.3, 0.0, R / 2)), (36, (0.3, 0.0, 0.8))])
    st.GetPrimAtPath("/World/Ground").CreateAttribute(
        "layeredGround:accumulationRate", Sdf.ValueTypeNames.Float, False, Sdf.VariabilityVarying).Set(SNOW_RATE)
    _save(st, ["/World/Ball"])


#: The cart: wheel radius and width, wheelbase (rear axle to front axle), track (wheel to
#: wheel across), and how far the wheels are pressed in. The front wheels steer (Ackermann:
#: each turned toward the turn's centre, on the rear axle's line), so no wheel skids.
WHEEL_R, WHEEL_W, WHEELBASE, TRACK, WHEEL_PRESS = 0.12, 0.05, 0.3, 0.3, 0.03
#: The rear axle's path: along y = -0.3 from x = -0.75 to 0.15, a left turn of CART_TURN m
#: radius through 270 degrees, then along x = -0.3 down to y = -0.62, across the two ruts
#: the cart made first (at y = -0.45 and -0.15).
CART_START, CART_TURN_X, CART_TURN, CART_END = (-0.75, -0.3), 0.15, 0.45, -0.62
CART_FRAMES = 96


def _cart_pose(s):
    """The rear axle's centre (x, y), the cart's heading (radians from +x) and whether it
    turns, ``s`` metres along its path."""
    (x0, y0), xt, r = CART_START, CART_TURN_X, CART_TURN
    first, arc = xt - x0, 1.5 * math.pi * r
    if s < first:
        return np.array([x0 + s, y0]), 0.0, False
    if s < first + arc:
        a = (s - first) / r  # counterclockwise about (xt, y0 + r)
        return np.array([xt + r * math.sin(a), y0 + r - r * math.cos(a)]), a, True
    return np.array([xt - r, y0 + r - (s - first - arc)]), 1.5 * math.pi, False


def _cart_length():
    return (CART_TURN_X - CART_START[0]) + 1.5 * math.pi * CART_TURN + (CART_START[1] + CART_TURN - CART_END)


def cart():
    """A cart on four wheels (Cylinders along their axles, 12 cm radius, pressed 3 cm in),
    each rolled by the distance it travels along its own heading over its radius, the
    front ones steered into the turn. The cart drives along, turns left through 270
    degrees and crosses the two ruts it made first; refill 0.3 on the ground pushes some
    of the mud the wheels raise there back into the old ruts."""
    st = _stage("cart", CART_FRAMES)
    author_ground_params(st.GetPrimAtPath("/World/Ground"), {"refill": 0.3})
    body = UsdGeom.Xform.Define(st, "/World/Cart")  # its origin: the rear axle's centre
    move, turn = body.AddTranslateOp(), body.AddRotateZOp()
    bed = UsdGeom.Cube.Define(st, "/World/Cart/Bed")  # rides above the wheels, never a collider
    bed.CreateSizeAttr(1.0)
    bed.CreateExtentAttr([Gf.Vec3f(-0.5), Gf.Vec3f(0.5)])
    bed.AddTranslateOp().Set(Gf.Vec3d(WHEELBASE / 2, 0.0, 0.17))
    bed.AddScaleOp().Set(Gf.Vec3f(WHEELBASE + 2 * WHEEL_R, TRACK + 0.1, 0.04))
    author_collider_api(bed.GetPrim(), enabled=False)
    wheels = {}
    for name, (front, side) in {"FrontLeft": (True, 1), "FrontRight": (True, -1), "RearLeft": (False, 1),
                                "RearRight": (False, -1)}.items():
        w = UsdGeom.Cylinder.Define(st, f"/World/Cart/{name}Wheel")
        w.CreateRadiusAttr(WHEEL_R)
        w.CreateHeightAttr(WHEEL_W)
        w.CreateAxisAttr(UsdGeom.Tokens.y)
        w.CreateExtentAttr([Gf.Vec3f(-WHEEL_R, -WHEEL_W / 2, -WHEEL_R), Gf.Vec3f(WHEEL_R, WHEEL_W / 2, WHEEL_R)])
        offset = np.array([WHEELBASE if front else 0.0, side * TRACK / 2])
        w.AddTranslateOp().Set(Gf.Vec3d(float(offset[0]), float(offset[1]), 0.0))
        steer = w.AddRotateZOp() if front else None
        wheels[name] = (offset, side, steer, w.AddRotateYOp())
    speed = _cart_length() / ((CART_FRAMES - 1) / 24.0)
    sub = 16  # each wheel's travel along its heading summed over steps of 1/16 frame
    rolled, last = {name: 0.0 for name in wheels}, None
    for k in range((CART_FRAMES - 1) * sub + 1):
        f = 1 + k / sub
        centre, heading, turning = _cart_pose(speed * (f - 1) / 24.0)
        c, s = math.cos(heading), math.sin(heading)
        at, steers = {}, {}
        for name, (offset, side, steer, _) in wheels.items():
            at[name] = centre + np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
            steers[name] = math.atan2(offset[0], CART_TURN - side * TRACK / 2) if steer and turning else 0.0
        if last is not None:
            for name in wheels:
                h = heading + steers[name]
                rolled[name] += float(np.dot(at[name] - last[name], (math.cos(h), math.sin(h))))
        last = at
        if k % sub == 0:
            move.Set(Gf.Vec3d(float(centre[0]), float(centre[1]), WHEEL_R - WHEEL_PRESS), f)
            turn.Set(math.degrees(heading), f)
            for name, (_, _, steer, roll) in wheels.items():
                if steer:
                    steer.Set(math.degrees(steers[name]), f)
                roll.Set(math.degrees(rolled[name] / WHEEL_R), f)  # forward: +y turns +z toward +x
    _save(st, [f"/World/Cart/{name}Wheel" for name in wheels])


def main() -> int:
    for fn in (ball_drop, ball_angle, ball_slide, rim_ramp, ball_surface, ball_tunnel, xing, walk, hill_roll,
               ball_revisit, double_step, sand_burrow, ball_drop_high_rim, road_crossing, two_weights,
               snowfall, cart):
        fn()
        print(f"wrote samples/{fn.__name__}.usda")
    return 0


if __name__ == "__main__":
    sys.exit(main())
