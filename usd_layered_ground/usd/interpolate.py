"""Linear interpolation of array samples, element for element as usd-core does it."""

from __future__ import annotations

import numpy as np


def usd_lerp(a: np.ndarray, b: np.ndarray, u: float) -> np.ndarray:
    """``(1 - u) a + u b`` as Usd interpolates two samples of a float array (each
    element in double, then back to float: GfLerp of floats) or of a vector array
    (as GfVec3f does: each product rounded to float, then a float sum). Two equal
    samples give their value back exactly."""
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    if a.ndim == 1:
        return ((1.0 - u) * a64 + u * b64).astype(a.dtype)
    return ((1.0 - u) * a64).astype(a.dtype) + (u * b64).astype(a.dtype)
