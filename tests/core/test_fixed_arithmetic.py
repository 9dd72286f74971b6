"""The geometry's arithmetic does not depend on the machine's BLAS or SIMD.

``core/fixed.py`` says why: a product handed to BLAS rounds by the kernel the
CPU picks. The first test reads every module of the package and fails on any
such product; the others check that the fixed-order functions compute what
they stand for, and that every close call breaks its tie the same way.
"""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

import usd_layered_ground
from usd_layered_ground.core import fixed
from usd_layered_ground.core import scanline
from usd_layered_ground.core.scanline import column_tops, columns_inside, columns_winding
from usd_layered_ground.core.nearest import nearest_candidate
from usd_layered_ground.core.shapes import MeshShape

PACKAGE = pathlib.Path(usd_layered_ground.__file__).parent
#: numpy's calls that hand a product to BLAS or LAPACK, or sum in an order of
#: their own (einsum)
BLAS_CALLS = {"dot", "matmul", "einsum", "tensordot", "inner", "vdot", "outer", "multi_dot", "cross_dot"}


def blas_products(source: str) -> list[tuple[int, str]]:
    """(line, what) of every BLAS-backed product in ``source``: the ``@``
    operator, numpy's product calls, and anything of ``linalg``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.MatMult):
            found.append((node.lineno, "@"))
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            name, owner = node.func.attr, node.func.value
            owner_name = owner.attr if isinstance(owner, ast.Attribute) else getattr(owner, "id", "")
            if owner_name == "linalg" or (name in BLAS_CALLS and owner_name in {"np", "numpy"}):
                found.append((node.lineno, f"{owner_name}.{name}"))
            elif name in {"dot", "matmul"} and owner_name not in {"fixed", "Gf"}:
                found.append((node.lineno, f".{name}()"))  # an ndarray's own a.dot(b)
        elif isinstance(node, ast.ImportFrom) and node.module and "linalg" in node.module:
            found.append((node.lineno, f"from {node.module}"))
    return found


def test_the_scanner_finds_each_kind_of_product():
    src = ("import numpy as np\nfrom numpy.linalg import inv\n"
           "a = b @ c\na @= b\nnp.dot(a, b)\nnp.einsum('ij,ij->i', a, b)\n"
           "np.linalg.norm(a)\na.dot(b)\nfixed.dot(a, b)\nnp.cross(a, b)\n")
    assert [what for _, what in blas_products(src)] == [
        "from numpy.linalg", "@", "@", "np.dot", "np.einsum", "linalg.norm", ".dot()"]


def test_no_module_of_the_package_calls_blas():
    found = [f"{path.relative_to(PACKAGE)}:{line}: {what}"
             for path in sorted(PACKAGE.rglob("*.py"))
             for line, what in blas_products(path.read_text())]
    assert not found, "BLAS-backed products (use core/fixed.py):\n" + "\n".join(found)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_fixed_products_match_numpy_to_rounding(rng):
    p = rng.normal(size=(50, 3))
    m = rng.normal(size=(4, 4))
    m[3] = [0, 0, 0, 1]
    np.testing.assert_allclose(fixed.dot(p, p[::-1]), np.einsum("ij,ij->i", p, p[::-1]), rtol=1e-13)
    np.testing.assert_allclose(fixed.norm(p), np.linalg.norm(p, axis=1), rtol=1e-14)
    np.testing.assert_allclose(fixed.transform(p, m[:3, :3]), p @ m[:3, :3].T, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fixed.affine(p, m), p @ m[:3, :3].T + m[:3, 3], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fixed.matmul(m, m.T), m @ m.T, rtol=1e-12, atol=1e-14)
    assert fixed.det3(m[:3, :3]) == pytest.approx(np.linalg.det(m[:3, :3]), rel=1e-12)
    np.testing.assert_allclose(fixed.inverse_affine(m), np.linalg.inv(m), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fixed.matmul(fixed.inverse_affine(m), m), np.eye(4), atol=1e-12)


def test_fixed_dot_sums_in_the_order_written():
    # (1e16 + 1) - 1e16 is 0 in float64, 1e16 + (1 - 1e16) is 1: the order shows
    a = np.array([[1e16, 1.0, -1e16]])
    b = np.ones((1, 3))
    assert fixed.dot(a, b)[0] == 0.0
    assert fixed.dot(a[:, ::-1].copy(), b)[0] == 0.0  # (-1e16 + 1) + 1e16 is 0 too
    assert fixed.dot(np.array([[1e16, -1e16, 1.0]]), b)[0] == 1.0  # (1e16 - 1e16) + 1


def test_fixed_arithmetic_is_the_same_bits_for_any_memory_layout(rng):
    # the same values, contiguous or strided, aligned or not: numpy's SIMD
    # loops take other paths for each, and an elementwise op rounds alike
    p = rng.normal(size=(301, 3))
    strided = np.empty((301, 6))
    strided[:, ::2] = p
    m = rng.normal(size=(3, 3))
    assert np.array_equal(fixed.transform(p, m), fixed.transform(strided[:, ::2], m))
    assert np.array_equal(fixed.dot(p[1:], p[1:]), fixed.dot(p, p)[1:])


# --- tie-breaks built on purpose ---------------------------------------------


def _two_triangle_square():
    """Two triangles sharing the diagonal edge (0,0)-(1,1) of the unit square, at z = 0."""
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("ulps", [-3, -1, 0, 1, 3])
def test_a_point_a_few_ulps_from_two_triangles_takes_the_first_candidate(ulps):
    # Above the shared edge, a few ulps to either side of it: the squared
    # distances to the two triangles differ by rounding alone, and the tie
    # goes to the first candidate (the nearest centroid) on either side.
    x = 0.37
    y = x
    for _ in range(abs(ulps)):
        y = np.nextafter(y, np.inf if ulps > 0 else -np.inf)
    v, t = _two_triangle_square()
    tris = np.take(v, t, axis=0)
    p = np.array([[x, y, 0.25]])
    from usd_layered_ground.core.mesh import closest_on_triangles
    for cand in (np.array([[0, 1]]), np.array([[1, 0]])):
        ct = tris[cand]
        _, d2 = closest_on_triangles(np.repeat(p[:, None], 2, axis=1), ct[:, :, 0], ct[:, :, 1], ct[:, :, 2])
        assert nearest_candidate(d2, cand, size=np.sqrt(2.0))[0] == 0


def test_a_clear_winner_is_not_a_tie():
    d2 = np.array([[0.25, 0.25 + 1e-6, 0.0]])
    assert nearest_candidate(d2, None, size=1.0)[0] == 2  # 0.0 wins outright
    d2 = np.array([[0.25 * (1 + 1e-15), 0.25, 9.0]])
    assert nearest_candidate(d2, None, size=1.0)[0] == 0  # a tie: the first, though not the least
    d2 = np.array([[0.25 + 1e-8, 0.25, 9.0]])  # 1e-8 apart in d2: 2e-8 in distance, past TIE
    assert nearest_candidate(d2, None, size=1.0)[0] == 1


def test_mesh_closest_on_a_shared_edge_is_the_same_whatever_the_triangle_order():
    # A closed box whose top is split on its diagonal; points over the split,
    # nudged by an ulp: the normal is the top's either way, and the triangle
    # chosen is the same when the mesh's triangles come in another order.
    v = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    import trimesh
    box = trimesh.convex.convex_hull(v)
    shape = MeshShape(box.vertices, box.faces)
    shuffled = MeshShape(box.vertices, box.faces[::-1].copy())
    s = np.linspace(0.1, 0.9, 9)
    p = np.stack([s, np.nextafter(s, 2.0), np.full_like(s, 1.3)], axis=1)
    for sh in (shape, shuffled):
        c = sh.closest(p)
        np.testing.assert_allclose(c.normals, np.tile([0.0, 0.0, 1.0], (len(p), 1)), atol=1e-12)
        np.testing.assert_allclose(c.points[:, 2], 1.0)


def test_a_column_grazing_an_edge_counts_its_crossing_once():
    # A tetrahedron-free check of the scanline: a closed box of 12 triangles,
    # columns exactly on the diagonals of its top and bottom faces and on its
    # side edges' projections. Each column inside the square crosses the top
    # and bottom once each (never twice at a shared edge, never zero times),
    # so a height inside the box is inside and one above is outside.
    import trimesh
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v = np.asarray(box.vertices, dtype=np.float64)
    tris = np.take(v, np.asarray(box.faces), axis=0)
    xs = np.array([-0.25, 0.0, 0.25])  # 0.0 and +-0.25 hit each face's diagonal
    ys = np.array([-0.25, 0.0, 0.25])
    heights = np.stack([np.full((3, 3), 0.2), np.full((3, 3), 0.7)])
    inside = columns_inside(tris, xs, ys, heights, sealed=True)
    assert inside[0].all() and not inside[1].any()
    w = columns_winding(tris, xs, ys, heights, sealed=True)
    assert (np.abs(w[0]) == 1).all() and (w[1] == 0).all()
    # the same for each diagonal point nudged an ulp either way
    for nudge in (np.inf, -np.inf):
        xn = np.nextafter(xs, nudge)
        assert columns_inside(tris, xn, xn, heights, sealed=True)[0].all()


def _tilted_sheet(n=7, slope=(0.3, -0.2), z0=1.0):
    """A grid mesh of the plane z = z0 + sx x + sy y over [0, 1]^2, split on alternate diagonals."""
    g = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(g, g)
    v = np.stack([x.ravel(), y.ravel(), z0 + slope[0] * x.ravel() + slope[1] * y.ravel()], axis=1)
    tris = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            tris += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    return np.take(v, np.array(tris), axis=0)


def test_column_tops_of_a_plane_are_the_plane():
    tris = _tilted_sheet()
    xs = np.linspace(0.0, 1.0, 13)  # on the mesh's vertices and edges, and between
    ys = np.linspace(0.0, 1.0, 11)
    h, hit = column_tops(tris, xs, ys)
    assert hit.all()
    np.testing.assert_allclose(h, 1.0 + 0.3 * xs[None, :] - 0.2 * ys[:, None], rtol=0, atol=1e-14)


def test_column_tops_takes_the_highest_sheet_and_misses_outside():
    tris = np.concatenate([_tilted_sheet(z0=1.0), _tilted_sheet(z0=2.0, slope=(0.0, 0.0))])
    h, hit = column_tops(tris, np.array([-0.5, 0.25, 0.5]), np.array([0.5, 1.5]))
    assert hit.tolist() == [[False, True, True], [False, False, False]]
    assert h[0, 1] == 2.0 and h[0, 2] == 2.0 and np.isneginf(h[0, 0])


def test_column_tops_of_a_window_are_the_whole_grids_bits(monkeypatch):
    # the rest surface of a region is sampled over its window alone: its
    # heights must be the whole ground's there, and chunking must not matter
    tris = _tilted_sheet(n=9, slope=(0.37, -0.11))
    xs, ys = np.linspace(0.0, 1.0, 41), np.linspace(0.0, 1.0, 37)
    whole, _ = column_tops(tris, xs, ys)
    part, _ = column_tops(tris, xs[7:19], ys[20:])
    assert np.array_equal(part, whole[20:, 7:19])
    monkeypatch.setattr(scanline, "_TOPS_CHUNK", 5)
    assert np.array_equal(column_tops(tris, xs, ys)[0], whole)


def test_a_normal_at_a_tie_is_the_normal_of_a_truly_nearest_triangle():
    # Points straight out from an icosphere's vertices: each is nearest to a vertex that
    # five or six triangles share, a tie. Against a brute-force float64 distance to every
    # triangle, the normal closest() gives is the face normal of one of the nearest ones
    # (the rim normals of the walk golden come from such ties at the walker's soles).
    import trimesh

    from usd_layered_ground.core.mesh import closest_on_triangles

    ico = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    shape = MeshShape(ico.vertices, ico.faces)
    p = np.asarray(ico.vertices)[::3] * 1.3
    near = shape.closest(p)
    tris = np.take(shape.vertices, shape.triangles, axis=0)
    face_n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    face_n /= np.linalg.norm(face_n, axis=1)[:, None]
    for q, n in zip(p, near.normals):
        _, d2 = closest_on_triangles(np.repeat(q[None], len(tris), axis=0), tris[:, 0], tris[:, 1], tris[:, 2])
        d = np.sqrt(d2)
        tied = np.flatnonzero(d <= d.min() + 1e-9)
        assert len(tied) >= 5  # a real tie
        assert np.max(face_n[tied] @ n) > 1 - 1e-12  # one of the tied faces' normal, exactly
