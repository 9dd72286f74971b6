"""The golden bakes: which sample, with which parameters.

Regenerate them, only on purpose and with the reason in the commit message::

    python -m tests.goldens [NAME ...]

The test suite bakes the same samples with the same parameters and compares
them with ``tests/golden/`` through the code of ``usdlayer diff``. The samples'
ground prims carry LayeredGroundAPI with the defaults authored; ``PARAMS`` sit
above them, as flags would.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"
SAMPLE_NAMES = ("ball_drop", "ball_angle", "ball_slide", "ball_surface", "ball_tunnel", "xing", "walk",
                "road_crossing", "two_weights", "snowfall", "cart")
#: Small grids keep the goldens small; every rule still acts on them.
PARAMS = {"cell_size": 0.05, "layer_count": 6, "tile_size": 16}
#: Samples whose behaviour needs other parameters over PARAMS: the cart's wheels are 5 cm wide,
#: one face of 0.05, whose centres then fall on their sides; at 0.025 both ruts are carved.
OWN = {"cart": {"cell_size": 0.025}}
#: Goldens of a sample under other parameters: name -> (sample, parameters over PARAMS).
#: The sand preset is conserve mode, whose balance is per collider: ``xing-sand``
#: has several colliders in one frame, ``ball_drop-sand`` one.
VARIANTS = {"ball_drop-sand": ("ball_drop", {"preset": "sand"}),
            "xing-sand": ("xing", {"preset": "sand"})}
#: Every golden's name: one per sample, then the variants.
GOLDEN_NAMES = SAMPLE_NAMES + tuple(VARIANTS)
#: Tolerances of the comparison: float32 noise between machines, far below a cell.
RTOL, ATOL = 1e-5, 1e-6


def bake_sample(name: str, out: Path) -> None:
    """Bake the golden NAME (a sample, or one of ``VARIANTS``) from a copy of
    its sample beside ``out``, so the relative sublayer path is the same
    wherever the bake is made."""
    sys.path.insert(0, str(ROOT))
    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    sample, extra = VARIANTS.get(name, (name, OWN.get(name, {})))
    src = out.parent / f"{sample}.usda"
    from samples import copy_sample

    copy_sample(sample, src)  # with its crate cache, if it sublayers one
    params = ParamSources(above=[("golden", {**PARAMS, **extra})])
    bake(BakeRequest(str(src), str(out), params, overwrite=True))


def main() -> int:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        for name in sys.argv[1:] or GOLDEN_NAMES:
            out = GOLDEN / f"{name}.usdc"
            bake_sample(name, Path(d) / out.name)
            shutil.copy(Path(d) / out.name, out)
            print(f"wrote {out.relative_to(ROOT)} ({out.stat().st_size:,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
