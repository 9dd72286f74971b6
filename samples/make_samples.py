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
from pxr import Gf, UsdGeom  # noqa: E402

from usd_layered_ground.params import merge  # noqa: E402
from samples import authoring as A  # noqa: E402
from usd_layered_ground.usdio.parameters import author_collider_api, author_ground_params  # noqa: E402

R = 0.25  # ball radius, metres
#: The parameters authored on each ground: those with a command-line flag.
AUTHORED = ("preset", "layers", "cell", "spacing", "tile")


def _stage(name: str, end: int):
    path = os.path.join(HERE, f"{name}.usda")
    if os.path.exists(path):
        os.remove(path)
    stage = A.new_stage(path, up="Z", start=1, end=end)
    ground = A.add_ground(stage, "/World/Ground", size=(2.0, 2.0))
    defaults = merge().values()
    author_ground_params(ground.GetPrim(), {k: defaults[k] for k in AUTHORED})
    return stage


def _save(stage, colliders: list[str]) -> None:
    for path in colliders:
        author_collider_api(stage.GetPrimAtPath(path))
    stage.Save()


def ball_drop():
    """Thesis Figs. 10, 27, 37-39: a ball falls in, sinks half its radius, stops."""
    st = _stage("ball_drop", 36)
    keys = [(t, (0.0, 0.0, 0.6 + (R / 2 - 0.6) * min(1.0, (t - 1) / 19) ** 2)) for t in range(1, 37)]
    A.add_sphere(st, "/World/Ball", R, keys)
    _save(st, ["/World/Ball"])


def ball_angle():
    """Figs. 40-42: the ball enters at an angle from above and moves forward."""
    st = _stage("ball_angle", 36)
    keys = [(t, (-0.6 + 0.6 * (t - 1) / 35, 0.0, 0.45 - 0.35 * (t - 1) / 35)) for t in range(1, 37)]
    A.add_sphere(st, "/World/Ball", R, keys)
    _save(st, ["/World/Ball"])


def ball_slide():
    """Figs. 43-45: the ball, half sunk, slides sideways and leaves a rimmed trail."""
    st = _stage("ball_slide", 48)
    keys = [(t, (-0.6 + 1.2 * (t - 1) / 47, 0.0, R / 2)) for t in range(1, 49)]
    A.add_sphere(st, "/World/Ball", R, keys)
    _save(st, ["/World/Ball"])


def ball_surface():
    """Figs. 46-48: the ball rises from below, bulges the top, then breaks through."""
    st = _stage("ball_surface", 40)
    keys = [(t, (0.0, 0.0, -0.75 + 0.95 * (t - 1) / 39)) for t in range(1, 41)]
    A.add_sphere(st, "/World/Ball", R * 0.8, keys)
    _save(st, ["/World/Ball"])


def ball_tunnel():
    """Figs. 49-50: down, along under the surface, and up again."""
    st = _stage("ball_tunnel", 72)
    # The default stack is 16 layers of 1/128 of the ground: 0.25 m deep.
    pts = [(1, (-0.7, 0.0, 0.2)), (18, (-0.45, 0.0, -0.12)), (54, (0.45, 0.0, -0.12)),
           (72, (0.7, 0.0, 0.2))]
    keys = []
    for t in range(1, 73):
        for (ta, a), (tb, b) in zip(pts, pts[1:]):
            if ta <= t <= tb:
                u = (t - ta) / (tb - ta)
                keys.append((t, tuple(a[i] + (b[i] - a[i]) * u for i in range(3))))
                break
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


def main() -> int:
    for fn in (ball_drop, ball_angle, ball_slide, ball_surface, ball_tunnel, xing):
        fn()
        print(f"wrote samples/{fn.__name__}.usda")
    return 0


if __name__ == "__main__":
    sys.exit(main())
