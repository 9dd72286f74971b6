"""An artist's edits of a baked frame, applied to the ground state: pure numpy.

``usdlayer bake IN OUT --edits edits.usda`` reads, at each edited frame, the
faces' opacities and the top layer's heights the artist set
(:mod:`..baking.edits_layer`), and makes them the ground state at that frame
(:func:`apply_edits`); the frames after it continue the method from there. The
state a re-bake starts from is read back from OUT's samples, which hold no
rim-locked vertices: :func:`infer_locked` finds them in OUT's normals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .displacement import top_normals
from .grid import rest_normals, vertices_of_faces
from .state import OPAQUE, GroundState

#: A top-layer normal further than this (per component) from the one its
#: geometry gives is a rim normal (see :func:`infer_locked`).
LOCK_TOLERANCE = 1e-4


@dataclass
class FrameEdits:
    """What an edits layer sets at one frame.

    opacity : {(layer, row, col): (fh, fw) uint8} — the tile's faces, 255 opaque, 0 carved
    heights : {(row, col): (fh + 1, fw + 1) float64} — top-layer heights, ground frame
    """

    opacity: dict[tuple[int, int, int], np.ndarray] = field(default_factory=dict)
    heights: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)


def quantize(opacity: np.ndarray) -> np.ndarray:
    """Opacities in [0, 1] as the state stores them: uint8, 1/255 steps (as every bake writes)."""
    return np.rint(np.asarray(opacity, dtype=np.float64) * OPAQUE).astype(np.uint8)


def apply_edits(state: GroundState, locked: np.ndarray, edits: FrameEdits) -> None:
    """Make ``edits`` the ground state: the edited faces and heights, then the normals
    that follow them.

    - A face the edit restores (carved before, not now) no longer bounds a hole:
      its vertices that touch no carved face of their layer lose their rim normal
      (the rest normal below the top layer, the geometry's on the top layer).
    - Heights the edit changes are the top layer's new displacement; the normals
      around them follow the new geometry, rim normals there included.
    - ``locked`` (the top layer's rim-locked vertices) loses the vertices whose
      normals now follow the geometry, so later frames treat them like any other.
    """
    g = state.grid
    regrow: list[tuple[int, int, int, int]] = []  # top-layer vertex windows whose normals follow
    for (k, r, c), op in sorted(edits.opacity.items()):
        j0, j1, i0, i1 = g.tile_faces(r, c)
        before = state.opacity[k, j0:j1, i0:i1].copy()
        state.set_opacity(k, (j0, j1, i0, i1), op)
        restored = (before == 0) & (op > 0)
        if not restored.any():
            continue
        # the restored faces' vertices, less those of a face still carved (one face around)
        a0, a1, b0, b1 = max(j0 - 1, 0), min(j1 + 1, g.nv), max(i0 - 1, 0), min(i1 + 1, g.nu)
        mask = np.zeros((a1 - a0, b1 - b0), dtype=bool)
        mask[j0 - a0:j1 - a0, i0 - b0:i1 - b0] = restored
        free = vertices_of_faces(mask) & ~vertices_of_faces(state.opacity[k, a0:a1, b0:b1] == 0)
        vj, vi = np.nonzero(free)
        vj, vi = vj + a0, vi + b0
        if k == 0:
            locked[vj, vi] = False
            regrow.append((a0, a1 + 1, b0, b1 + 1))
        else:
            state.set_normals(k, vj, vi, state.rest_normals[vj, vi])
    for (r, c), h in sorted(edits.heights.items()):
        j0, j1, i0, i1 = g.tile_faces(r, c)
        win = (j0, j1 + 1, i0, i1 + 1)
        d = np.asarray(h, dtype=np.float64) - state.rest[j0:j1 + 1, i0:i1 + 1]
        changed = state.displacement[j0:j1 + 1, i0:i1 + 1] != d
        if not changed.any():
            continue
        state.set_displacement(win, d)
        # the changed vertices and their neighbours: their normals follow the new heights
        jj, ii = np.nonzero(changed)
        a0, a1 = max(int(jj.min()) + j0 - 1, 0), min(int(jj.max()) + j0 + 2, g.nv + 1)
        b0, b1 = max(int(ii.min()) + i0 - 1, 0), min(int(ii.max()) + i0 + 2, g.nu + 1)
        locked[jj + j0, ii + i0] = False
        regrow.append((a0, a1, b0, b1))
    for win in regrow:
        top_normals(state, win, locked)


def infer_locked(state: GroundState) -> np.ndarray:
    """(nv + 1, nu + 1) bool — the top layer's rim-locked vertices, found in its normals.

    A bake keeps a rim normal where a collider turned one (III.2.3), and gives
    every other top-layer vertex its geometry's normal. OUT records no lock, so a
    vertex whose normal differs from its geometry's by more than
    :data:`LOCK_TOLERANCE` is taken as locked. Only tiles whose normals ever left
    the rest surface's are looked at.
    """
    g = state.grid
    locked = np.zeros((g.nv + 1, g.nu + 1), dtype=bool)
    for r in range(g.tiles_v):
        for c in range(g.tiles_u):
            if not state.has_normal_overrides(0, r, c):
                continue
            j0, j1, i0, i1 = g.tile_faces(r, c)
            a0, a1, b0, b1 = max(j0 - 1, 0), min(j1 + 2, g.nv + 1), max(i0 - 1, 0), min(i1 + 2, g.nu + 1)
            h = state.rest[a0:a1, b0:b1] + state.displacement[a0:a1, b0:b1]
            geo = rest_normals(h, g.du, g.dv)[j0 - a0:j1 + 1 - a0, i0 - b0:i1 + 1 - b0]
            now = state.normals_tile(0, r, c)
            locked[j0:j1 + 1, i0:i1 + 1] |= (np.abs(now - geo) > LOCK_TOLERANCE).any(axis=-1)
    return locked
