"""What a bake of a grid needs in memory, and the check before it allocates."""

from __future__ import annotations

import os

from ..core.grid import Grid
from ..errors import UsageError

#: Bytes per face per layer that a bake holds at its peak: the uint8 opacity,
#: and the float32 normals of a tile once its normals differ from rest (at
#: worst, every tile of every layer: a collider that sweeps the whole stack).
_BYTES_PER_FACE_LAYER = 1 + 12
#: Bytes per top-layer vertex: rest and displacement (float64), rest normals
#: (float32 x 3), the rim lock, the float64 gradients and stack that computing
#: the rest normals holds for a moment, and the rest class's points, UVs and
#: normals before the first save.
_BYTES_PER_VERTEX = 8 + 8 + 12 + 1 + 8 * 6 + 12 + 8 + 12
#: Bytes per tile mesh: the specs of its rest-class prim and attributes, and
#: of the overs a layer gets where it changes (measured: about 7 KiB each
#: with usd-core 26.11), per layer at worst.
_BYTES_PER_TILE_LAYER = 8 * 2**10
#: Fraction of the machine's available memory a bake may plan to use.
MEMORY_FRACTION = 0.8


def memory_estimate(grid: Grid, save_mib: float = 96, window: Grid | None = None) -> int:
    """Bytes a bake of this grid holds at its peak (see the constants above),
    with up to ``save_mib`` MiB of samples authored between two saves; a
    region bake's state covers ``window`` alone, its layout the whole grid."""
    w = grid if window is None else window
    faces = w.nu * w.nv
    verts = (w.nu + 1) * (w.nv + 1)
    return (faces * grid.layers * _BYTES_PER_FACE_LAYER + verts * _BYTES_PER_VERTEX + faces * 8
            + grid.tiles_u * grid.tiles_v * grid.layers * _BYTES_PER_TILE_LAYER + int(save_mib * 2**20))


def available_memory() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def regions_that_fit(grid: Grid, save_mib: float, have: int) -> int | None:
    """The fewest regions N whose share of the ground (1/N of its faces, the
    layout whole) fits in ``have`` bytes, or None when none does."""
    fixed = memory_estimate(grid, save_mib, window=grid.window(0, 0, 0, 0))
    per_ground = memory_estimate(grid, save_mib) - fixed
    if fixed >= have:
        return None
    return max(2, -(-per_ground // (have - fixed)))


def check_memory(grid: Grid, save_mib: float = 96, *, window: Grid | None = None,
                 region: tuple[int, int] | None = None) -> None:
    need, have = memory_estimate(grid, save_mib, window), int(available_memory() * MEMORY_FRACTION)
    if need > have:
        what = (f"region {region[0]}/{region[1]} ({window.nu} x {window.nv} faces) of a "
                if region is not None and window is not None else "a ")
        fits = regions_that_fit(grid, save_mib, have)
        hint = (f"; bake it in regions (--region K/N, --workers), about {fits} or more if the colliders "
                f"spread over the ground" if fits is not None and region is None else "")
        raise UsageError(
            f"{what}{grid.nu} x {grid.nv}-face, {grid.layers}-layer ground needs about "
            f"{need / 2**30:.1f} GiB, over the limit of {have / 2**30:.1f} GiB "
            f"({MEMORY_FRACTION:.0%} of available memory); use a larger --cell-size or a smaller "
            f"--layer-count{hint}")
