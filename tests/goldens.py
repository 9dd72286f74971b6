"""The golden bakes: which sample, with which parameters.

Regenerate them, only on purpose and with the reason in the commit message::

    python -m tests.goldens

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
SAMPLE_NAMES = ("ball_drop", "ball_angle", "ball_slide", "ball_surface", "ball_tunnel", "xing", "walk")
#: Small grids keep the goldens small; every rule still acts on them.
PARAMS = {"cell": 0.05, "layers": 6, "tile": 16}
#: Tolerances of the comparison: float32 noise between machines, far below a cell.
RTOL, ATOL = 1e-5, 1e-6


def bake_sample(name: str, out: Path) -> None:
    """Bake samples/NAME.usda from a copy beside ``out``, so the relative
    sublayer path is the same wherever the bake is made."""
    sys.path.insert(0, str(ROOT))
    from usd_layered_ground.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    src = out.parent / f"{name}.usda"
    shutil.copy(ROOT / "samples" / f"{name}.usda", src)
    params = ParamSources(above=[("golden", dict(PARAMS))])
    bake(BakeRequest(str(src), str(out), params, overwrite=True))


def main() -> int:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        for name in SAMPLE_NAMES:
            out = GOLDEN / f"{name}.usdc"
            bake_sample(name, Path(d) / out.name)
            shutil.copy(Path(d) / out.name, out)
            print(f"wrote {out.relative_to(ROOT)} ({out.stat().st_size:,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
