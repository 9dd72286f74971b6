"""Vector arithmetic whose bits do not depend on the machine: fixed order, no BLAS.

numpy hands ``@``, ``np.dot``, ``np.matmul``, ``np.inner``, ``np.tensordot`` and
``np.linalg`` to BLAS and LAPACK, whose kernels are chosen at run time by the
CPU (and by ``OPENBLAS_CORETYPE`` and the thread count): they sum in another
order and fuse multiply-adds where the CPU has them, so the same product
rounds differently on another machine. A point that lies a rounding error from
a triangle is then inside on one machine and outside on the next, a rim vertex
takes its normal from another triangle, and a bake is no longer the same bake.

Every function here is built from elementwise ufuncs (multiply, add, subtract,
divide, sqrt), each correctly rounded by IEEE 754 whatever SIMD width numpy's
dispatch runs it at, in the order written: ``(a0 b0 + a1 b1) + a2 b2``. The
package computes its geometry with these (``tests/core/test_fixed_arithmetic.py``
checks that no module calls a BLAS-backed product).
"""

from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) — the dot products of the last axes of ``a`` and ``b`` (..., 3),
    summed in order."""
    t = np.multiply(a, b)  # one contiguous pass; the sums read its strided columns
    out = t[..., 0] + t[..., 1]
    out += t[..., 2]
    return out


def dot2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) — :func:`dot` of (..., 2) vectors."""
    t = np.multiply(a, b)
    return t[..., 0] + t[..., 1]


def norm(a: np.ndarray) -> np.ndarray:
    """(...,) — the lengths of the last axis of ``a`` (..., 3) or (..., 2)."""
    a = np.asarray(a)
    return np.sqrt(dot(a, a) if a.shape[-1] == 3 else dot2(a, a))


def vector_norm(v) -> float:
    """The length of one vector (3,) or (2,), as a float."""
    return float(norm(np.asarray(v, dtype=np.float64)))


def transform(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, 3) float64 — rows ``p`` (N, 3) times the transpose of ``m`` (3, 3):
    ``p @ m.T``, each point's image under the column-vector matrix ``m``."""
    return _apply(p, m, None)


def affine(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, 3) float64 — points ``p`` (N, 3) under the affine (4, 4) column-vector
    matrix ``m``: ``p @ m[:3, :3].T + m[:3, 3]``, the translation added last."""
    m = np.asarray(m, dtype=np.float64)
    return _apply(p, m[:3, :3], m[:3, 3].tolist())


#: below this many points one broadcast product per column of ``m`` is faster than
#: gathering the point columns first; both sum each coordinate in the same order
_SMALL = 64


def _apply(p, m, offset) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    if len(p) < _SMALL:  # a pose's corners, a handful of points: fewer numpy calls
        out = p[:, 0:1] * m[:, 0]
        out += p[:, 1:2] * m[:, 1]
        out += p[:, 2:3] * m[:, 2]
        if offset is not None:
            out += offset
        return out
    x, y, z = (np.ascontiguousarray(p[:, k]) for k in range(3))  # the columns, read once each
    out = np.empty((len(p), 3))
    for d in range(3):
        row = m[d].tolist()
        col = x * row[0]
        col += y * row[1]
        col += z * row[2]
        if offset is not None:
            col += offset[d]
        out[:, d] = col
    return out


def matvec(m: np.ndarray, v) -> np.ndarray:
    """(3,) float64 — the (3, 3) matrix ``m`` times the vector ``v`` (3,), each row
    summed in order (in Python floats: IEEE 754 doubles, the same bits as numpy's)."""
    x, y, z = np.asarray(v, dtype=np.float64).tolist()
    return np.array([a * x + b * y + c * z for a, b, c in np.asarray(m, dtype=np.float64).tolist()])


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) float64 — the product of two small matrices (n, k) and (k, m),
    each entry summed over k in order."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    out = a[:, 0:1] * b[0]
    for k in range(1, a.shape[1]):
        out += a[:, k:k + 1] * b[k]
    return out


def det3(m: np.ndarray) -> float:
    """The determinant of a 3 x 3 matrix, by cofactors of its first row."""
    (a, b, c), (d, e, f), (g, h, i) = np.asarray(m, dtype=np.float64).tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def inverse_affine(m: np.ndarray) -> np.ndarray:
    """(4, 4) float64 — the inverse of an affine column-vector matrix (its last
    row 0, 0, 0, 1): the 3 x 3 part by its adjugate over its determinant, the
    translation by the inverse's product with it, in Python floats (IEEE 754
    doubles, in the order written). Raises ZeroDivisionError for a singular
    matrix (the caller has refused those already)."""
    m = np.asarray(m, dtype=np.float64)
    (a, b, c, tx), (d, e, f, ty), (g, h, i, tz) = m[:3].tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    adj = [[e * i - f * h, c * h - b * i, b * f - c * e],
           [f * g - d * i, a * i - c * g, c * d - a * f],
           [d * h - e * g, b * g - a * h, a * e - b * d]]
    rows = [[x / det for x in row] for row in adj]
    inv = [[*r, -(r[0] * tx + r[1] * ty + r[2] * tz)] for r in rows]
    return np.array([*inv, [0.0, 0.0, 0.0, 1.0]])
