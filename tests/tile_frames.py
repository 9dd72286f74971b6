"""What contract v4 changed against a v3 bake of the same input, checked spec by spec.

    python -m tests.tile_frames OLD_V3.usdc NEW_V4.usdc [...]   (pairs; exit 1 on any other difference)

A v4 bake is a v3 bake with every tile in its own frame (README, The output):
the only differences allowed are the contract version in ``/LayeredGround``'s
customData, the new parameter ``layeredGround:uvs`` (true), each rest tile's
``xformOp:translate`` and ``xformOpOrder``, and tile ``points`` and ``extent``
(defaults and every sample, at the same times) that equal the v3 values once
the tile's translate is added, within the float32 rounding of a stage
coordinate. Everything else must be identical to the bit.
"""

from __future__ import annotations

import re
import sys

import numpy as np
from pxr import Sdf

from usd_layered_ground.tools.diff import describe_difference
from usd_layered_ground.usd import contract as C
from usd_layered_ground.tools.layer_diff import compare_layers
from usd_layered_ground.usd.stage_files import open_layer

_TILE_ATTR = re.compile(r"^<(/LayeredGround(?:\{holes=\w+\})?(?:/Layer_\d+|/Rest)/Tile_(\d+)_(\d+))\.([\w:]+)>")
#: |v3 - (v4 + translate)| allowed, relative to the largest coordinate: float32 rounding.
RTOL = 2.0 ** -22


def _translate(layer: Sdf.Layer, r: int, c: int) -> np.ndarray:
    a = layer.GetAttributeAtPath(f"{C.rest_tile_path(r, c)}.{C.TILE_TRANSLATE}")
    return np.asarray(a.default, dtype=np.float64)


def _placed(old, new, offset: np.ndarray) -> str | None:
    """None when v3 value ``old`` is v4 value ``new`` plus ``offset``, else what differs."""
    a, b = np.asarray(old, np.float64), np.asarray(new, np.float64) + offset
    if a.shape != b.shape:
        return f"shapes {a.shape} and {b.shape}"
    err = float(np.abs(a - b).max()) if a.size else 0.0
    tol = RTOL * max(1.0, float(np.abs(a).max()) if a.size else 0.0)
    return None if err <= tol else f"off by {err:g} (tolerance {tol:g})"


def unexpected_differences(old_path: str, new_path: str, *, normals: bool = True) -> list[str]:
    """Every difference between a v3 and a v4 bake of one input that the tile frames do not explain.
    ``normals=False`` leaves the layers' normals out (see ``tests/output/test_tile_frames.py``)."""
    la, lb = open_layer(old_path), open_layer(new_path)
    lines: list[str] = []
    compare_layers(la, lb, lambda a, b: describe_difference(a, b, rtol=0, atol=0), lines.append)
    out = []
    for line in lines:
        m = _TILE_ATTR.match(line)
        if m and m.group(1).startswith(C.REST_PATH) and m.group(4) in (C.TILE_TRANSLATE, "xformOpOrder") \
                and line.endswith("only in B"):
            continue  # the rest tile's frame
        if any(line.startswith(f"<{C.GROUND_PATH}.{C.param_attr(n)}>: attribute only in B")
               for n in ("uvs", "refill", "reposeAngle", "settleRate")):  # v4's, and v5's (off here)
            continue
        if line.startswith(f"<{C.GROUND_PATH}> customData differs"):
            da = dict(la.GetPrimAtPath(C.GROUND_PATH).customData[C.CUSTOM_DATA_KEY])
            db = dict(lb.GetPrimAtPath(C.GROUND_PATH).customData[C.CUSTOM_DATA_KEY])
            if (da.pop(C.CONTRACT_VERSION_KEY), db.pop(C.CONTRACT_VERSION_KEY)) in ((3, 4), (3, 5)) and \
                    describe_difference(da, db, rtol=0, atol=0) is None:
                continue
        if m and m.group(4) in ("points", "extent") and (" default differs" in line or " at t=" in line):
            continue  # checked below, as placed values
        if not normals and m and m.group(4) == "primvars:normals" and " at t=" in line:
            continue
        out.append(line)
    if lb.GetAttributeAtPath(f"{C.GROUND_PATH}.{C.param_attr('uvs')}").default is not True:
        out.append("the v4 bake's layeredGround:uvs is not true")
    for path in _attributes(la):
        name = path.name
        m = _TILE_ATTR.match(f"<{path}>")
        if name not in ("points", "extent") or not m or lb.GetAttributeAtPath(path) is None:
            continue
        offset = _translate(lb, int(m.group(2)), int(m.group(3)))
        pairs = [("default", la.GetAttributeAtPath(path).default, lb.GetAttributeAtPath(path).default)]
        pairs += [(f"t={t:g}", la.QueryTimeSample(path, t), lb.QueryTimeSample(path, t))
                  for t in la.ListTimeSamplesForPath(path) if t in lb.ListTimeSamplesForPath(path)]
        for when, a, b in pairs:
            if (a is None) != (b is None):
                out.append(f"<{path}> {when}: a value in one bake only")
            elif a is not None and (why := _placed(a, b, offset)):
                out.append(f"<{path}> {when}: v3 is not v4 + the tile's translate: {why}")
    return out


def _attributes(layer: Sdf.Layer) -> list[Sdf.Path]:
    paths: list[Sdf.Path] = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: paths.append(p) if p.IsPropertyPath() else None)
    return paths


def main(argv: list[str]) -> int:
    bad = 0
    for old, new in zip(argv[::2], argv[1::2]):
        lines = unexpected_differences(old, new)
        print(f"{new}: {'only the tile frames differ' if not lines else f'{len(lines)} other differences'}")
        for line in lines[:10]:
            print("   ", line)
        bad += bool(lines)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
