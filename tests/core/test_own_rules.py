"""apply_rules with a collider's own rule parameters (ColliderFrame.rules), by hand on the pure core:
rules equal to the ground's change nothing, bit for bit, on the path that uses them; a collider's own
scale, highest rise and conserve mode act on its proposal alone; the order of colliders never matters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from usd_layered_ground.core.collision import Posed, collide
from usd_layered_ground.core.grid import Grid, face_centre_heights, vertices_of_faces
from usd_layered_ground.core.motion import ColliderFrame
from usd_layered_ground.core.rules import Ledger, RuleParams, apply_rules
from usd_layered_ground.core.shapes import Sphere
from usd_layered_ground.core.state import GroundState

GRID = Grid(x0=-10.5, y0=-4.5, du=1.0, dv=1.0, nu=21, nv=9, layers=3, spacing=1.0, tile=4)
#: rings 0.5 and 0.25 of the depth, filters of half-width 1: a collider's rise reaches 3 vertices
RP = RuleParams(np.array([0.5, 0.25]), np.array([1, 1]), 1.0, 1e9, False, 0.5, 45.0, 0.0, False)


def _run(spots, own=None, *, rp=RP, ledger=None, reverse=False):
    """Balls just under the surface at ground x ``spots`` (name -> x), each carving one top face,
    ``own``: name -> its own RuleParams. Returns (displacement, ledger); the state is ``_run.state``."""
    state = GroundState(GRID, np.zeros((GRID.nv + 1, GRID.nu + 1)))
    frames = []
    for name, x in spots.items():
        m = np.eye(4)
        m[:3, 3] = (x, 0.0, -0.2)
        cf = ColliderFrame(Posed(name, Sphere(0.6), m), np.array([0.0, 0.0, -1.0]), rules=(own or {}).get(name))
        cf.hits = collide(GRID, face_centre_heights(state.rest), cf.posed)
        state.carve_stack(cf.hits[0].stack_start, cf.hits[0].window, cf.hits[0].stack)
        frames.append(cf)
    ledger = ledger if ledger is not None else Ledger({n: 0.5 for n in spots}, {})
    apply_rules(state, frames[::-1] if reverse else frames, rp,
                np.zeros((GRID.nv + 1, GRID.nu + 1), dtype=bool), ledger=ledger)
    _run.state = state
    return state.displacement, ledger


APART = {"/A": -6.0, "/B": 6.0}
NEAR = {"/A": -1.0, "/B": 2.0}  # their rises meet


@pytest.mark.parametrize("spots", [APART, NEAR])
@pytest.mark.parametrize("conserve", [False, True])
def test_own_rules_equal_to_the_ground_s_change_nothing(spots, conserve):
    rp = dataclasses.replace(RP, conserve=conserve)
    base, books = _run(spots, rp=rp)
    same, again = _run(spots, {"/A": dataclasses.replace(rp)}, rp=rp)
    assert np.array_equal(base, same) and books == again
    assert base.max() > 0


def test_an_own_scale_0_raises_nothing_around_its_collider_and_leaves_the_other_s_rise():
    base, _ = _run(APART)
    got, _ = _run(APART, {"/A": dataclasses.replace(RP, scale=0.0)})
    assert base[:, :11].max() > 0 and got[:, :11].max() == 0.0
    assert np.array_equal(got[:, 11:], base[:, 11:])


def test_an_own_highest_rise_caps_its_collider_only():
    """/B's own cap is the ground's cap for /B alone, above or below the ground's."""
    base, _ = _run(APART)
    low = dataclasses.replace(RP, max_height=0.5 * base.max())
    capped, _ = _run(APART, rp=low)
    assert capped[:, 11:].max() < base[:, 11:].max()
    got, _ = _run(APART, {"/B": low})
    assert np.array_equal(got[:, 11:], capped[:, 11:]) and np.array_equal(got[:, :11], base[:, :11])
    got, _ = _run(APART, {"/A": RP}, rp=low)  # the ground's cap below /A's own: /A rises to its own
    assert np.array_equal(got[:, :11], base[:, :11]) and np.array_equal(got[:, 11:], capped[:, 11:])


def test_an_own_conserve_mode_balances_its_collider_alone():
    """The ground's conserve mode off, /A's on: /A displaces its need (its carved volume on the
    books, less its own compression), /B rises as without conserve mode."""
    base, _ = _run(APART)
    own = dataclasses.replace(RP, conserve=True, compression=0.2)
    got, books = _run(APART, {"/A": own}, ledger=Ledger({"/A": 0.5, "/B": 0.5}, {}))
    assert books.displaced["/A"] == pytest.approx(0.8 * 0.5, abs=1e-9)
    assert got[:, :11].sum() == pytest.approx(0.4, abs=1e-9)
    assert np.array_equal(got[:, 11:], base[:, 11:]) and "/B" not in books.displaced
    # and the other way round: the ground's on, /B's own off
    ground = dataclasses.replace(RP, conserve=True)
    got, books = _run(APART, {"/B": RP}, rp=ground, ledger=Ledger({"/A": 0.3, "/B": 0.5}, {}))
    assert books.displaced["/A"] == pytest.approx(0.3, abs=1e-9) and "/B" not in books.displaced
    assert np.array_equal(got[:, 11:], base[:, 11:])


@pytest.mark.parametrize("conserve", [False, True])
def test_where_rises_meet_the_order_of_colliders_never_matters(conserve):
    own = {"/A": dataclasses.replace(RP, scale=3.0, ring_heights=np.array([0.2, 0.6]), conserve=conserve),
           "/B": dataclasses.replace(RP, scale=0.5, blend_fraction=0.1, compression=0.4)}
    a, books_a = _run(NEAR, own)
    b, books_b = _run(NEAR, own, reverse=True)
    assert np.array_equal(a, b) and books_a == books_b
    if conserve:
        return
    # the higher rise stands, whichever collider's rules made it; the carved faces keep their corners at rest
    carved = vertices_of_faces(_run.state.opacity[0] == 0)
    alone_a, _ = _run({"/A": NEAR["/A"]}, own)
    alone_b, _ = _run({"/B": NEAR["/B"]}, own)
    assert np.array_equal(a, np.where(carved, 0.0, np.maximum(alone_a, alone_b)))
    assert (alone_a > alone_b).any() and (alone_b > alone_a).any() and (np.minimum(alone_a, alone_b) > 0).any()
