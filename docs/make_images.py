"""Regenerate the slice images in docs/images/: ``python docs/make_images.py [NAME ...]``.

Each sample in samples/ is baked with default settings into a temporary folder
and previewed at one telling frame with ``usdlayer preview --slice``. Run it
from anywhere; it uses the package in this checkout, not an installed one.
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
    ("walk", 60, "top", "a skinned biped's walk across mud: a line of footprints, each foot "
                        "pressed in heel first and pushed off at the toe, with raised rims"),
]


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
    return 0


if __name__ == "__main__":
    sys.exit(main())
