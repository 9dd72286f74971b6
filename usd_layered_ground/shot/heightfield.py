"""Height-field rest surfaces: an image read with OpenImageIO, sampled
bilinearly over the ground rectangle (``restSurface = "heightField"``).

The image covers the ground rectangle with the registration that
``usdlayer maps`` writes (docs/maps.md): by default pixel centres are the
grid's vertices at the rectangle's corners (``vertex``), and image up is
ground +y (``yUp``: row 0 is the rectangle's far edge). An image whose header
names ``usdlayer:registration`` (``vertex`` or ``face``) or
``usdlayer:rowOrder`` (``yUp`` or ``yDown``) is read as it says, so a map
fed back as a rest surface lands where it was taken.

Pixel values are read as float (8- and 16-bit images as 0 to 1), from one
channel; the rest height at a point is the ground's own height plus
``offset`` plus ``scale`` times the sampled value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SceneError

REGISTRATIONS = ("vertex", "face")
ROW_ORDERS = ("yUp", "yDown")


@dataclass
class HeightField:
    """An image's pixels, (H, W) float64, and where they sit."""

    path: str
    values: np.ndarray
    registration: str = "vertex"
    row_order: str = "yUp"

    def sample(self, rect: tuple[float, float, float, float], xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """(len(ys), len(xs)) float64 — the image sampled bilinearly at ground
        points, the border pixels held beyond the outermost centres."""
        from scipy import ndimage

        u, v = self._pixels(rect, xs, ys)
        vv, uu = np.meshgrid(v, u, indexing="ij")
        return ndimage.map_coordinates(self.values, [vv.ravel(), uu.ravel()], order=1,
                                       mode="nearest").reshape(len(ys), len(xs))

    def sample_points(self, rect: tuple[float, float, float, float], x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The image sampled bilinearly at points (x[n], y[n]), any shape alike, as :meth:`sample`."""
        from scipy import ndimage

        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        u, v = self._pixels(rect, x.ravel(), y.ravel())
        return ndimage.map_coordinates(self.values, [v, u], order=1, mode="nearest").reshape(x.shape)

    def _pixels(self, rect, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel column and row coordinates of ground x and y (the registration's centres)."""
        h, w = self.values.shape
        x0, y0, x1, y1 = rect
        if self.registration == "vertex":
            u = (xs - x0) / (x1 - x0) * (w - 1) if w > 1 else np.zeros_like(xs)
            v = (ys - y0) / (y1 - y0) * (h - 1) if h > 1 else np.zeros_like(ys)
        else:  # pixel centres at the centres of a w x h grid of cells over the rectangle
            u = (xs - x0) / (x1 - x0) * w - 0.5
            v = (ys - y0) / (y1 - y0) * h - 0.5
        if self.row_order == "yUp":
            v = (h - 1) - v
        return u, v


def read_height_field(path: str, channel: int = 0, *, origin: str = "restHeightField") -> HeightField:
    """Read channel ``channel`` of the image at ``path``; SceneError in one line
    when it cannot be read, has no such channel, or holds a non-finite value."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        reason = " ".join(oiio.geterror().split()) or "OpenImageIO cannot read it"
        raise SceneError(f"{origin} @{path}@: {reason}")
    try:
        spec = inp.spec()
        if not 0 <= channel < spec.nchannels:
            raise SceneError(f"{origin} @{path}@ has {spec.nchannels} channel(s) "
                             f"({', '.join(spec.channelnames)}); channel {channel} is not one of them")
        pixels = inp.read_image(0, 0, channel, channel + 1, oiio.FLOAT)
        attrs = {name: spec.getattribute(name) for name in ("usdlayer:registration", "usdlayer:rowOrder")}
    finally:
        inp.close()
    if pixels is None:
        raise SceneError(f"{origin} @{path}@: {' '.join(oiio.geterror().split()) or 'cannot read its pixels'}")
    values = np.asarray(pixels, dtype=np.float64).reshape(spec.height, spec.width)
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        r, c = (int(x) for x in bad[0])
        raise SceneError(f"{origin} @{path}@ has a non-finite value ({values[r, c]}) at pixel "
                         f"column {c}, row {r}")
    reg = attrs["usdlayer:registration"] or "vertex"
    rows = attrs["usdlayer:rowOrder"] or "yUp"
    if reg not in REGISTRATIONS or rows not in ROW_ORDERS:
        raise SceneError(f"{origin} @{path}@: its header's usdlayer:registration {reg!r} or "
                         f"usdlayer:rowOrder {rows!r} is not one this bake reads "
                         f"({'/'.join(REGISTRATIONS)}, {'/'.join(ROW_ORDERS)})")
    return HeightField(path, values, reg, rows)


def height_range(field: HeightField, scale: float, offset: float, base: float) -> tuple[float, float]:
    """(lowest, highest) rest height the field can give."""
    lo, hi = float(field.values.min()), float(field.values.max())
    a, b = base + offset + scale * lo, base + offset + scale * hi
    if not (math.isfinite(a) and math.isfinite(b)):
        raise SceneError(f"restHeightField @{field.path}@ scaled by {scale:g} overflows")
    return min(a, b), max(a, b)
