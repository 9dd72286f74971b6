"""Motion per contact: a deforming collider moves differently where it touches the ground.

A walking character's centre glides forward while its planted heel is still
and its toe pushes back. Taking the whole collider's velocity would make
every footprint a lateral trail. So, for a deforming collider (a mesh whose
points change, a skinned character), each connected region of faces it
covers is a *contact* with its own motion, taken from the collider's own
points there:

- the contact's points are the collider's vertices over the region's faces
  (grown by one face) and at most ``ceiling`` high (the top of the layer
  volume): the vertices actually in the ground;
- its velocity is their mean motion since the previous frame (the same
  vertex, a frame apart), its centre their mean position, its bottom their
  lowest height;
- the motion case (thesis IV.6), the rim gating (III.2.3) and the rings'
  depth (IV.6.1) of that contact follow from these.

A contact with no point under the ceiling (the mesh passed through it between
samples) uses the points over its region at any height; one with none at all
keeps the collider's own velocity. Sub-steps follow the same points
(:func:`contact_displacement`): a swinging foot above the ground does not
sub-step the whole body.
"""

from __future__ import annotations

import numpy as np

from . import fixed
from .collision import LayerHit, Posed
from .grid import Grid
from .motion import ColliderFrame

#: 8-connectivity: faces that touch at a corner belong to one contact.
_EIGHT = np.ones((3, 3), dtype=bool)


def contact_displacement(before: Posed, now: Posed, ceiling: float) -> float | None:
    """The largest motion, stage units, of a deforming collider's points that are
    at most ``ceiling`` high at either pose; None when it has no such points
    (or is no deforming mesh with the same vertex count at both)."""
    a, b = before.ground_vertices, now.ground_vertices
    if a is None or b is None or a.shape != b.shape:
        return None
    near = (a[:, 2] <= ceiling) | (b[:, 2] <= ceiling)
    if not near.any():
        return 0.0
    return float(np.max(fixed.norm(b[near] - a[near])))


def split_contacts(grid: Grid, cf: ColliderFrame, before: Posed | None,
                   ceiling: float) -> list[ColliderFrame]:
    """``cf`` as one frame per contact (see the module's docstring), or
    ``[cf]`` when it has one contact or no points to follow."""
    from scipy import ndimage  # (on first use: importing SciPy is 0.3 s of a start-up)
    now = cf.posed.ground_vertices
    prev = None if before is None else before.ground_vertices
    if not cf.hits or now is None or prev is None or prev.shape != now.shape:
        return [cf]
    u0 = min(h.window[0] for h in cf.hits)
    u1 = max(h.window[1] for h in cf.hits)
    v0 = min(h.window[2] for h in cf.hits)
    v1 = max(h.window[3] for h in cf.hits)
    foot = np.zeros((u1 - u0, v1 - v0), dtype=bool)
    for h in cf.hits:
        a0, a1, b0, b1 = h.window
        foot[a0 - u0:a1 - u0, b0 - v0:b1 - v0] |= h.mask
    labels, count = ndimage.label(foot, structure=_EIGHT)
    out = []
    for n, sl in enumerate(ndimage.find_objects(labels), start=1):
        region = (sl[0].start + u0, sl[0].stop + u0, sl[1].start + v0, sl[1].stop + v0)
        hits = _restrict(cf.hits, labels == n, (u0, v0))
        contact = _contact(grid, cf, region, hits, now, prev, ceiling)
        if count > 1:
            contact.label = f"{cf.posed.name} (contact {n})"
        out.append(contact)
    return out


def _restrict(hits: list[LayerHit], mask: np.ndarray, origin: tuple[int, int]) -> list[LayerHit]:
    """The hits, each masked to one contact's faces (``mask`` over the union window at ``origin``)."""
    u0, v0 = origin
    out = []
    for h in hits:
        a0, a1, b0, b1 = h.window
        m = h.mask & mask[a0 - u0:a1 - u0, b0 - v0:b1 - v0]
        if m.any():
            out.append(LayerHit(h.layer, h.window, m, h.stack, h.stack_start))
    return out


def _contact(grid: Grid, cf: ColliderFrame, region: tuple[int, int, int, int], hits: list[LayerHit],
             now: np.ndarray, prev: np.ndarray, ceiling: float) -> ColliderFrame:
    j0, j1, i0, i1 = region
    i0, i1, j0, j1 = i0 + grid.i_off, i1 + grid.i_off, j0 + grid.j_off, j1 + grid.j_off
    x0, x1 = grid.x0 + (i0 - 1) * grid.du, grid.x0 + (i1 + 1) * grid.du
    y0, y1 = grid.y0 + (j0 - 1) * grid.dv, grid.y0 + (j1 + 1) * grid.dv
    over = (now[:, 0] >= x0) & (now[:, 0] <= x1) & (now[:, 1] >= y0) & (now[:, 1] <= y1)
    sel = over & (now[:, 2] <= ceiling)
    if not sel.any():
        sel = over
    if not sel.any():
        return ColliderFrame(cf.posed, cf.velocity, hits, region=region, rules=cf.rules)
    pts = now[sel]
    return ColliderFrame(cf.posed, (pts - prev[sel]).mean(axis=0), hits, region=region,
                         contact_centre=pts.mean(axis=0), contact_bottom=float(pts[:, 2].min()),
                         rules=cf.rules)
