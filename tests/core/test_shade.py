"""Rim normals that shade (core.shade): hand-computed blends toward the faces' mean."""

from __future__ import annotations

import numpy as np

from usd_layered_ground.core.shade import shaded

UP = np.array([0.0, 0.0, 1.0])


def test_a_downward_rim_normal_over_flat_faces_turns_horizontal():
    """n = (0.8, 0, -0.6) over four flat faces: m = up, t = 0.6, n + t m = (0.8, 0, 0): (1, 0, 0)."""
    got = shaded(np.array([[0.8, 0.0, -0.6]]), np.tile(UP, (1, 4, 1)), np.ones((1, 4), bool))
    assert np.allclose(got, [[1.0, 0.0, 0.0]], atol=1e-15)


def test_the_least_blend_meets_the_steepest_face_exactly():
    """Two faces, up and tilted 45 degrees toward +x; n = normalize(-1, 0, -0.2). By hand:
    m = (0.38268, 0, 0.92388); t_up = 0.21229, t_tilted = 0.90061; the larger gives
    n' = normalize(-0.63593, 0, 0.63593) = (-0.70711, 0, 0.70711): square to the tilted face,
    45 degrees off the flat one."""
    tilt = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    n = np.array([[-1.0, 0.0, -0.2]]) / np.hypot(1.0, 0.2)
    got = shaded(n, np.array([[UP, tilt]]), np.ones((1, 2), bool))
    assert np.allclose(got, [[-np.sqrt(0.5), 0.0, np.sqrt(0.5)]], atol=1e-12)
    assert abs(got[0] @ tilt) < 1e-12 and got[0] @ UP > 0.7


def test_a_normal_facing_every_face_is_kept_bit_for_bit_and_carved_faces_do_not_count():
    n = np.array([[0.6, 0.0, 0.8], [0.8, 0.0, -0.6]])
    faces = np.tile(UP, (2, 4, 1))
    present = np.array([[True] * 4, [False] * 4])  # the second vertex's faces are all carved
    got = shaded(n, faces, present)
    assert np.array_equal(got, n)


def test_every_blend_faces_no_uncarved_face_away():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    f = np.concatenate([rng.uniform(-0.7, 0.7, (500, 4, 2)), np.ones((500, 4, 1))], axis=2)  # tilts under 45 degrees
    f /= np.linalg.norm(f, axis=2, keepdims=True)
    present = rng.random((500, 4)) < 0.8
    got = shaded(n, f, present)
    dots = np.einsum("nd,nfd->nf", got, f)
    assert np.all(dots[present] >= -1e-12)
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0)
    kept = ~(present & (np.einsum("nd,nfd->nf", n, f) < 0)).any(axis=1)
    assert np.array_equal(got[kept], n[kept]) and kept.any() and not kept.all()


def test_a_blend_stops_where_a_face_bounds_it_and_a_fold_takes_the_mean():
    """n = normalize(1, 0, -0.1) faces away from the flat faces only.
    - With a face tilted 60 degrees toward +x (which n faces): m = (0.5, 0, 0.866), t =
      0.0995 / 0.866: n' meets the flat face exactly and still faces the tilted one.
    - With a face (0.6, 0, -0.8) that m turns away from (dot -0.447): it bounds t from above
      (0.677 / 0.447 = 1.51), above the flat faces' 0.111: n' = (1, 0, 0), facing all three.
    - With an upside-down face n turns away from and m too (a fold): no t meets it; of n (its
      worst dot -0.0995) and m = up (dot -1 with that face), n is kept."""
    n = np.array([[1.0, 0.0, -0.1]]) / np.hypot(1.0, 0.1)
    tilt = np.array([np.sqrt(0.75), 0.0, 0.5])
    got = shaded(n, np.array([[UP, tilt]]), np.ones((1, 2), bool))[0]
    assert abs(got @ UP) < 1e-12 and got @ tilt > 0.8
    down = np.array([0.6, 0.0, -0.8])
    got = shaded(n, np.array([[UP, UP, down]]), np.ones((1, 3), bool))[0]
    assert np.allclose(got, [1.0, 0.0, 0.0], atol=1e-12) and got @ down > 0.59
    flip = np.array([0.0, 0.0, -1.0])
    got = shaded(np.array([[1.0, 0.0, 0.1]]) / np.hypot(1.0, 0.1), np.array([[UP, UP, UP, flip]]),
                 np.ones((1, 4), bool))[0]
    assert np.allclose(got, np.array([1.0, 0.0, 0.1]) / np.hypot(1.0, 0.1))


def test_a_fold_takes_the_mean_where_it_faces_the_worst_face_less_away():
    """n = normalize(1, 0, -0.3) over two flat faces (dot -0.287), an upside-down one (+0.287) and
    one tilted toward -x, f = normalize(-1, 0, 0.2) (dot -0.995). m = normalize(2 up + down + f)
    = (-0.634, 0, 0.774): the upside-down face bounds t from above (0.287 / 0.774 = 0.37), f from
    below (0.995 / 0.774 = 1.29): a fold. n's worst dot is -0.995, m's -0.774 (the upside-down
    face): m is kept."""
    flip = np.array([0.0, 0.0, -1.0])
    f = np.array([-1.0, 0.0, 0.2]) / np.hypot(1.0, 0.2)
    n = np.array([[1.0, 0.0, -0.3]]) / np.hypot(1.0, 0.3)
    got = shaded(n, np.array([[UP, UP, flip, f]]), np.ones((1, 4), bool))[0]
    m = 2 * UP + flip + f
    m /= np.linalg.norm(m)
    assert np.allclose(got, m, atol=1e-12)
    assert min(got @ UP, got @ flip, got @ f) > min(n[0] @ UP, n[0] @ flip, n[0] @ f)
