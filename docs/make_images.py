"""Regenerate the slice images in docs/images/: ``python docs/make_images.py [NAME ...]``.

Each sample in samples/ is baked with default settings into a temporary folder
and previewed at one telling frame with ``usdlayer preview --slice``. Run it
from anywhere; it uses the package in this checkout, not an installed one.
Given names, it makes only those images (``ball_revisit``: the edits image).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's package, even when another is installed

from usd_layered_ground import cli  # noqa: E402

WIDTH = 800

#: sample, frame, slice (or "top" for a top view), and what the frame shows (thesis figure it echoes)
SHOTS = [
    ("ball_drop", 36, "x=0", "the ball at rest, half its radius in: a bowl through the top "
                             "layers, the layers below it whole (Fig. 38)"),
    ("ball_angle", 36, "y=0", "entry at an angle from the left: the hole's walls step back "
                              "further on the entry side (Fig. 41)"),
    ("ball_slide", 40, "y=0", "sliding sideways along x: a trench as long as the path so far "
                              "(Fig. 44)"),
    ("ball_surface", 22, "y=0", "rising from below, not yet through: a cavity under intact top "
                                "layers (Fig. 47)"),
    ("ball_tunnel", 72, "y=0", "down, along under the surface and up again: holes where the "
                               "ball went in and came out, the top layers standing over the "
                               "tunnel and whole layers below it (Fig. 49)"),
    ("xing", 96, "y=0", "the inchworm's path: a surface trail, a dive under the twig with top "
                        "layers left standing over the tunnel, and the way back up"),
    ("rim_ramp", 48, "y=0.25", "a keyed parameter: displacementScale keyed from 0 at frame 1 to 4 "
                               "at frame 48, sliced beside the trail: the rim the ball pushed up "
                               "grows from nothing where it started to its full height where it is"),
    ("hill_roll", 48, "y=0", "a height-field rest surface (hill.exr): the layers follow the hill, "
                             "and the ball's trench follows them over the crest"),
    ("double_step", 40, "y=0", "refill: a ball presses a footprint and lifts out, a second presses "
                               "beside it, and the mud it pushes up runs back into the first"),
    ("sand_burrow", 72, "y=0", "settling in sand: the ball burrowed in, along and out; its tunnel's "
                               "roof fell in behind it and the holes slumped to the angle of repose"),
    ("walk", 60, "top", "a skinned biped's walk across mud: a line of footprints, each foot "
                        "pressed in heel first and pushed off at the toe, with raised rims"),
    ("road_crossing", 72, "top", "painted softness: the walker crosses a road painted on the ground "
                                 "(primvars:layeredGround:softness 0 from x = 0 to 0.7 m, 1 on the mud): "
                                 "footprints up to the road and beyond it, none on it"),
    ("two_weights", 48, "x=0", "a collider's own rule parameters: two balls at the same depth; the "
                               "heavy one (left: displacementScale 3, its own ringHeights, "
                               "displacementMax 6) pushes up a high rim, the light one (right: "
                               "displacementScale 0.5, compression 0.5) hardly any"),
    ("snowfall", 40, "y=0", "trails that fill back in (accumulationRate 2.5 layer spacings a second): "
                            "the ball slid from left to right over frames 1 to 30 and lifted out; the "
                            "oldest part of its trail has filled most, and by frame 120 all of it"),
    ("cart", 96, "top", "a cart's four rolling wheels (the front ones steered) leave two ruts on the "
                        "straights, four in the turn, and cross the first two on the way out"),
]


#: The re-bake with edits (README, Editing a frame): ball_revisit as baked at frame 17, the
#: frame the edits fill (18), and frame 40, where the second ball has carved it again.
EDIT_FRAMES = (("as baked", 17), ("edited", 18), ("re-baked", 40))


def edit_images(tmp: Path, out_dir: Path) -> int:
    """docs/images/ball_revisit_edit.png: three slices through y = 0, one above the other."""
    import shutil

    import numpy as np
    import OpenImageIO as oiio

    shot, baked = Path(tmp) / "ball_revisit.usda", Path(tmp) / "ball_revisit.usdc"
    for name in ("ball_revisit.usda", "ball_revisit_edits.usda"):
        shutil.copy(ROOT / "samples" / name, Path(tmp) / name)
    rc = cli.main(["bake", str(shot), str(baked), "-qq"])
    if rc:
        return rc
    before = Path(tmp) / "ball_revisit_as_baked.usdc"
    shutil.copy(baked, before)
    rc = cli.main(["bake", str(shot), str(baked), "--edits", str(Path(tmp) / "ball_revisit_edits.usda"), "-qq"])
    if rc:
        return rc
    pixels = []
    for i, (_, frame) in enumerate(EDIT_FRAMES):
        png = Path(tmp) / f"edit_{i}.png"
        rc = cli.main(["preview", str(before if i == 0 else baked), "--frame", str(frame), "--slice",
                       "y=0", "-o", str(png), "--width", str(WIDTH)])
        if rc:
            return rc
        pixels.append(oiio.ImageBuf(str(png)).get_pixels(oiio.FLOAT))
    w = max(p.shape[1] for p in pixels)
    row = np.concatenate([np.pad(p, ((0, 8), (0, w - p.shape[1]), (0, 0)), constant_values=1.0)
                          for p in pixels], axis=0)[:-8]
    out = oiio.ImageBuf(oiio.ImageSpec(row.shape[1], row.shape[0], row.shape[2], oiio.FLOAT))
    out.set_pixels(oiio.ROI(), np.ascontiguousarray(row))
    image = out_dir / "ball_revisit_edit.png"
    out.write(str(image), oiio.UINT8)
    print(f"wrote {image.relative_to(ROOT)} ({image.stat().st_size // 1024} KB)")
    return 0


#: Refinement (README, The output): ball_drop_high_rim at frame 36, sliced through the ball
#: (y = 0.5), baked with refine 1 (the carving grid alone) above and refine 4 below.
REFINE_SHOT = ("ball_drop_high_rim", 36, "y=0.5", ("1", "4"))


def refine_images(tmp: Path, out_dir: Path) -> int:
    """docs/images/ball_drop_high_rim.png: the high rim off (refine 1) over on (refine 4)."""
    import numpy as np
    import OpenImageIO as oiio

    name, frame, slice_spec, factors = REFINE_SHOT
    pixels = []
    for f in factors:
        baked, png = Path(tmp) / f"{name}_{f}.usdc", Path(tmp) / f"{name}_{f}.png"
        rc = cli.main(["bake", str(ROOT / "samples" / f"{name}.usda"), str(baked), "--refine", f, "-qq"])
        rc = rc or cli.main(["preview", str(baked), "--frame", str(frame), "--slice", slice_spec,
                             "-o", str(png), "--width", str(WIDTH)])
        if rc:
            return rc
        pixels.append(oiio.ImageBuf(str(png)).get_pixels(oiio.FLOAT))
    row = np.concatenate([np.pad(pixels[0], ((0, 8), (0, 0), (0, 0)), constant_values=1.0), pixels[1]])
    out = oiio.ImageBuf(oiio.ImageSpec(row.shape[1], row.shape[0], row.shape[2], oiio.FLOAT))
    out.set_pixels(oiio.ROI(), np.ascontiguousarray(row))
    image = out_dir / f"{name}.png"
    out.write(str(image), oiio.UINT8)
    print(f"wrote {image.relative_to(ROOT)} ({image.stat().st_size // 1024} KB)")
    return 0


def main() -> int:
    out_dir = ROOT / "docs" / "images"
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="usdlayer-docs-") as tmp:
        for name, frame, slice_spec, _ in SHOTS:
            if sys.argv[1:] and name not in sys.argv[1:]:
                continue
            baked = Path(tmp) / f"{name}.usdc"
            rc = cli.main(["bake", str(ROOT / "samples" / f"{name}.usda"), str(baked), "-qq"])
            if rc:
                return rc
            image = out_dir / f"{name}.png"
            view = ["--top"] if slice_spec == "top" else ["--slice", slice_spec]
            rc = cli.main(["preview", str(baked), "--frame", str(frame), *view,
                           "-o", str(image), "--width", str(WIDTH)])
            if rc:
                return rc
            print(f"wrote {image.relative_to(ROOT)} ({image.stat().st_size // 1024} KB)")
        if not sys.argv[1:] or REFINE_SHOT[0] in sys.argv[1:]:
            rc = refine_images(Path(tmp), out_dir)
            if rc:
                return rc
        if sys.argv[1:] and "ball_revisit" not in sys.argv[1:]:
            return 0
        return edit_images(Path(tmp), out_dir)


if __name__ == "__main__":
    sys.exit(main())
