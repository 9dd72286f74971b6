"""A collider's own rule parameters (LayeredGroundColliderAPI's ringHeights, displacementScale,
displacementMax, blendFraction, compression, conserve): only authored values count; they rank
above the ground's value whatever its source; a collider's own equal to the ground's is the
bake without it; displacementScale 0 leaves no rise around its collider while another's
rises stay those it makes alone; they may be keyed (a key wakes a still collider); bakes do
not depend on collider order or the region split; bad values are one line; --edits checks them.

Oracles: bakes of the same shot without the override, or with one collider alone (far apart,
the other collider's rings and filter cannot reach its rise), compared with rtol = atol = 0."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Sdf, Usd

from samples import authoring as A
from usd_layered_ground.baking import plan as regions
from usd_layered_ground.baking.baker import Baker, BakeRequest
from usd_layered_ground.params import ParamSources
from usd_layered_ground.regions import merge as region_merge
from usd_layered_ground.tools.diff import diff_files
from usd_layered_ground.tools.preview import layer_heights, layer_opacity
from usd_layered_ground.usd import contract as C

from ..helpers import cli, one_error_line

GRID = {"cell_size": 0.05, "layer_count": 4, "tile_size": 8}
FLAGS = ["--cell-size", "0.05", "--layer-count", "4", "--tile-size", "8", "-qq"]
#: ground x of each ball: 1.6 apart, so one's rings and filter (12 faces) never reach the other's rise
SPOTS = {"Heavy": -0.8, "Light": 0.8}
FLOAT = Sdf.ValueTypeNames.Float


def shot(path, own=None, *, order=("Heavy", "Light"), spots=SPOTS, end=10, still_from=None):
    """Two balls sinking into a 3 x 1 ground; ``own``: {ball: {attribute: value, or {t: value}}}
    authored with LayeredGroundColliderAPI. ``still_from``: the balls stop at that frame."""
    path.parent.mkdir(exist_ok=True)
    st = A.new_stage(str(path), up="Z", start=1, end=end)
    A.add_ground(st, "/World/Ground", size=(3.0, 1.0))
    for name in order:
        if name not in spots:
            continue
        x = spots[name]
        stop = still_from or end
        A.add_sphere(st, f"/World/{name}", 0.15, [(1, (x, 0.0, 0.3)), (stop, (x + 0.05, 0.0, 0.02))])
        for attr, value in (own or {}).get(name, {}).items():
            prim = st.GetPrimAtPath(f"/World/{name}")
            prim.AddAppliedSchema("LayeredGroundColliderAPI")
            kind = {"ringHeights": Sdf.ValueTypeNames.FloatArray, "conserve": Sdf.ValueTypeNames.Bool}.get(attr, FLOAT)
            a = prim.CreateAttribute(f"layeredGround:{attr}", kind)
            for t, v in (value.items() if isinstance(value, dict) else [(None, value)]):
                a.Set(v) if t is None else a.Set(v, t)
    st.Save()
    return path


def bake(inp, out, region=None, **kw):
    return Baker(BakeRequest(str(inp), str(out), ParamSources(above=[("test", {**GRID, **kw})]),
                             overwrite=True, region=region)).run()


def top(out, t=10) -> np.ndarray:
    return layer_heights(C.open_bake(str(out)), 0, t)


def halves(h: np.ndarray):
    """The Heavy (x < 0) and the Light (x > 0) halves of a vertex field."""
    mid = h.shape[1] // 2
    return h[:, :mid], h[:, mid + 1:]


def record(out) -> dict | None:
    """The colliders' own rule parameters a bake records, or None."""
    bk = C.open_bake(str(out))
    text = dict(bk.layer.GetPrimAtPath(C.GROUND_PATH).customData)[C.CUSTOM_DATA_KEY].get(C.COLLIDER_RULES)
    return None if text is None else json.loads(text)


def _same(a, b) -> None:
    d = diff_files(str(a), str(b), rtol=0, atol=0)
    assert d.count == 0, "\n".join(d.lines)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    d = tmp_path_factory.mktemp("plain")
    bake(shot(d / "both" / "shot.usda"), d / "both.usdc")
    bake(shot(d / "light" / "shot.usda", spots={"Light": SPOTS["Light"]}), d / "light.usdc")
    return d


def test_an_own_value_equal_to_the_ground_s_is_the_bake_without_it(plain, tmp_path):
    """Mud's own values authored on Heavy (one of them keyed, every key mud's): they change
    nothing, so they are no art direction: the bake is the one without them (diff --rtol 0
    --atol 0 finds nothing: no record, stamped as before). With one value of them other than
    mud's, the record holds that one alone, and the bake is v8."""
    mud = {"displacementScale": 2.0, "ringHeights": [0.1, 0.3, 0.1, 0, 0, 0, 0], "compression": 0.0,
           "displacementMax": 3.0, "blendFraction": {1: 0.5, 10: 0.5}}
    bake(shot(tmp_path / "eq" / "shot.usda", {"Heavy": mud}), tmp_path / "eq.usdc")
    _same(plain / "both.usdc", tmp_path / "eq.usdc")
    assert record(tmp_path / "eq.usdc") is None and record(plain / "both.usdc") is None
    assert C.open_bake(str(tmp_path / "eq.usdc")).version == C.open_bake(str(plain / "both.usdc")).version < 8
    bake(shot(tmp_path / "one" / "shot.usda", {"Heavy": {**mud, "compression": 0.25}}), tmp_path / "one.usdc")
    assert record(tmp_path / "one.usdc") == {"/World/Heavy": {"compression": 0.25}}
    assert C.open_bake(str(tmp_path / "one.usdc")).version == C.ART_VERSION == 8


def test_displacement_scale_0_leaves_no_rise_around_its_collider_only(plain, tmp_path):
    inp = shot(tmp_path / "zero" / "shot.usda", {"Heavy": {"displacementScale": 0.0}})
    bake(inp, tmp_path / "zero.usdc")
    heavy, light = halves(top(tmp_path / "zero.usdc"))
    was_heavy, _ = halves(top(plain / "both.usdc"))
    assert was_heavy.max() > 0.02  # the ground's scale raises a rim there
    assert heavy.max() == 0.0  # no rise at all around Heavy (a flat ground at 0)
    assert np.array_equal(light, halves(top(plain / "light.usdc"))[1])  # Light's as it makes it alone
    for k in range(GRID["layer_count"]):  # it still carves as before
        assert np.array_equal(layer_opacity(C.open_bake(str(tmp_path / "zero.usdc")), k, 10),
                              layer_opacity(C.open_bake(str(plain / "both.usdc")), k, 10))


def test_a_collider_s_own_value_outranks_a_flag_which_sets_the_ground(plain, tmp_path):
    """--displacement-scale 4 sets the ground; Heavy authors 2: Heavy's rim is the default bake's,
    Light's the rim of scale 4."""
    inp = shot(tmp_path / "rank" / "shot.usda", {"Heavy": {"displacementScale": 2.0}})
    bake(inp, tmp_path / "rank.usdc", displacement_scale=4.0)
    bake(plain / "both" / "shot.usda", tmp_path / "four.usdc", displacement_scale=4.0)
    heavy, light = halves(top(tmp_path / "rank.usdc"))
    assert np.array_equal(heavy, halves(top(plain / "both.usdc"))[0])
    assert np.array_equal(light, halves(top(tmp_path / "four.usdc"))[1])
    assert light.max() > heavy.max()


def test_an_own_displacement_max_caps_its_own_rim(plain, tmp_path):
    inp = shot(tmp_path / "cap" / "shot.usda", {"Heavy": {"displacementMax": 0.2}, "Light": {"displacementMax": 50.0}})
    bake(inp, tmp_path / "cap.usdc", displacement_max=0.5)
    heavy, light = halves(top(tmp_path / "cap.usdc"))
    spacing = 0.05
    assert heavy.max() == pytest.approx(0.2 * spacing, rel=1e-6)  # capped at 0.2 spacings
    assert light.max() > 0.5 * spacing  # above the ground's cap, below its own
    assert np.array_equal(light, halves(top(plain / "light.usdc"))[1])  # mud's 3 spacings never reached


def test_a_keyed_own_value_is_read_at_every_frame_and_wakes_a_still_collider(tmp_path):
    """Heavy alone stops at frame 6; its scale is 0 to frame 8, then 4: it is still (its result
    is in the state, so a bake leaves it out), yet its rim rises at frame 9 (its rules changed),
    and not before."""
    keys = {1: 0.0, 8: 0.0, 9: 4.0}
    alone = {"Heavy": SPOTS["Heavy"]}
    inp = shot(tmp_path / "keyed" / "shot.usda", {"Heavy": {"displacementScale": keys}}, end=12, still_from=6,
               spots=alone)
    zero = shot(tmp_path / "zero" / "shot.usda", {"Heavy": {"displacementScale": 0.0}}, end=12, still_from=6,
                spots=alone)
    bake(inp, tmp_path / "keyed.usdc")
    bake(zero, tmp_path / "zero.usdc")
    for t in (5, 8):
        assert np.array_equal(top(tmp_path / "keyed.usdc", t), top(tmp_path / "zero.usdc", t))
        assert halves(top(tmp_path / "keyed.usdc", t))[0].max() == 0.0
    assert halves(top(tmp_path / "keyed.usdc", 9))[0].max() > 0.02
    report = bake(inp, tmp_path / "again.usdc")
    assert [f.inside_queries["/World/Heavy"] for f in report.frames[6:10]] == [0, 0, 1, 0]  # woken at 9
    assert record(tmp_path / "keyed.usdc") == {"/World/Heavy": {"displacementScale": {"keyed": [[1.0, 0.0], [8.0, 0.0], [9.0, 4.0]]}}}


def test_where_rings_meet_the_higher_rise_stands_whatever_the_collider_order(tmp_path):
    """Two balls close together with their own ring heights and scales: the bake is the same,
    sample for sample, with the colliders in either order in the stage."""
    own = {"Heavy": {"displacementScale": 4.0, "ringHeights": [0.3, 0.3, 0.2, 0.1, 0, 0, 0]},
           "Light": {"displacementScale": 1.0, "blendFraction": 0.1, "compression": 0.3}}
    near = {"Heavy": -0.15, "Light": 0.2}
    a = shot(tmp_path / "ab" / "shot.usda", own, spots=near)
    b = shot(tmp_path / "ba" / "shot.usda", own, spots=near, order=("Light", "Heavy"))
    bake(a, tmp_path / "ab.usdc")
    bake(b, tmp_path / "ba.usdc")
    _same(tmp_path / "ab.usdc", tmp_path / "ba.usdc")
    # and their rings meet: the result differs from either collider's rules for both
    bake(shot(tmp_path / "none" / "shot.usda", spots=near), tmp_path / "none.usdc")
    assert not np.array_equal(top(tmp_path / "ab.usdc"), top(tmp_path / "none.usdc"))


def _crowd(path):
    """Four balls far apart at the corners of an 8 x 8 ground, each with its own rules, two crossing
    in the middle, one of them with its own."""
    st = A.new_stage(str(path), up="Z", start=1, end=12)
    A.add_ground(st, "/World/Ground", size=(8.0, 8.0))
    own = [{"displacementScale": 0.0}, {"displacementScale": 5.0, "compression": 0.2},
           {"ringHeights": [0.4, 0.2, 0.1, 0, 0, 0, 0]}, {}]
    balls = [(f"Ball{i}", (x, y), own[i]) for i, (x, y) in enumerate([(-3.2, -3.2), (3.0, -3.2), (-3.2, 3.0),
                                                                      (3.0, 3.0)])]
    for name, (x, y), values in balls:
        A.add_sphere(st, f"/World/{name}", 0.25, [(1, (x, y, 0.6)), (6, (x + 0.2, y, -0.1)), (12, (x + 0.6, y + 0.1, -0.1))])
    A.add_sphere(st, "/World/PairA", 0.2, [(1, (-0.4, 0.0, 0.5)), (12, (0.4, 0.0, -0.1))])
    A.add_sphere(st, "/World/PairB", 0.2, [(1, (0.4, 0.3, 0.5)), (12, (-0.3, 0.1, -0.1))])
    for name, values in [*((n, v) for n, _, v in balls), ("PairA", {"displacementMax": 0.5, "blendFraction": 1.0})]:
        prim = st.GetPrimAtPath(f"/World/{name}")
        for attr, v in values.items():
            prim.AddAppliedSchema("LayeredGroundColliderAPI")
            kind = Sdf.ValueTypeNames.FloatArray if attr == "ringHeights" else FLOAT
            prim.CreateAttribute(f"layeredGround:{attr}", kind).Set(v)
    st.Save()
    return path


@pytest.mark.parametrize("n", [2, 3])
def test_regions_merged_are_the_serial_bake_with_own_rules(tmp_path, n):
    inp = _crowd(tmp_path / "crowd.usda")
    bake(inp, tmp_path / "serial.usdc")
    out = tmp_path / f"split{n}.usdc"
    baked = []
    for k in range(1, n + 1):
        b = Baker(BakeRequest(str(inp), str(regions.region_path(out, k, n)),
                              ParamSources(above=[("test", GRID)]), overwrite=True, region=(k, n)))
        baked.append([c.path for c in b.colliders])
        b.run()
    assert all(baked) and sum(map(len, baked)) == 6  # each region bakes some of the colliders
    region_merge.merge(out)
    _same(tmp_path / "serial.usdc", out)  # the record included: every collider's, whatever the region
    assert sorted(record(out)) == ["/World/Ball0", "/World/Ball1", "/World/Ball2", "/World/PairA"]


def test_bad_own_values_are_one_line_naming_the_attribute(tmp_path):
    cases = [
        ({"ringHeights": [0.1, 0.3, 0.1]}, "attribute </World/Heavy>.layeredGround:ringHeights = [0.1, 0.3, 0.1]: "
                                           "has 3 values but ring_count = 7 (layeredGround:ringCount, from preset mud)"),
        ({"displacementScale": -1.0}, "attribute </World/Heavy>.layeredGround:displacementScale = -1: must be 0 to 100"),
        ({"compression": {1: 0.5, 5: 1.5}},
         "attribute </World/Heavy>.layeredGround:compression at time 5 = 1.5: must be 0 to 1"),
    ]
    for i, (own, message) in enumerate(cases):
        inp = shot(tmp_path / f"bad{i}.usda", {"Heavy": own})
        code, err = cli("bake", inp, tmp_path / f"bad{i}.usdc", *FLAGS)
        assert code == 2 and one_error_line(err).startswith(f"usdlayer: error: {message}"), err
        assert not (tmp_path / f"bad{i}.usdc").exists()
    # authored without the API on the collider: it would be ignored, so it is refused
    inp = shot(tmp_path / "noapi" / "shot.usda")
    st = Usd.Stage.Open(str(inp))
    st.GetPrimAtPath("/World/Light").CreateAttribute("layeredGround:displacementScale", FLOAT).Set(1.0)
    st.Save()
    code, err = cli("bake", inp, tmp_path / "noapi.usdc", *FLAGS)
    assert code == 2 and "attribute </World/Light>.layeredGround:displacementScale is authored on a collider " \
                         "without LayeredGroundColliderAPI" in one_error_line(err), err
    # what a bake would otherwise ignore: a misspelt name, a parameter only the ground has (both on a
    # collider with the API), a rule parameter on a group without the API
    for name, prim, api, message in (
            ("displacmentScale", "/World/Heavy", True, "attribute </World/Heavy>.layeredGround:displacmentScale is "
                                                        "not a LayeredGroundColliderAPI property (misspelt?)"),
            ("refill", "/World/Heavy", True, "attribute </World/Heavy>.layeredGround:refill is a parameter of the "
                                             "ground (LayeredGroundAPI), not of a collider"),
            ("displacementScale", "/World", False, "attribute </World>.layeredGround:displacementScale is authored "
                                                   "on a group without LayeredGroundColliderAPI")):
        inp = shot(tmp_path / name / "shot.usda")
        st = Usd.Stage.Open(str(inp))
        target = st.GetPrimAtPath(prim)
        if api:
            target.AddAppliedSchema("LayeredGroundColliderAPI")
        target.CreateAttribute(f"layeredGround:{name}", FLOAT).Set(0.5)
        st.Save()
        code, err = cli("bake", inp, tmp_path / f"{name}.usdc", *FLAGS)
        assert code == 2 and message in one_error_line(err), err
        assert not (tmp_path / f"{name}.usdc").exists()
    # a collider's conserve mode where the ground refines
    inp = shot(tmp_path / "refine" / "shot.usda", {"Heavy": {"conserve": True}})
    code, err = cli("bake", inp, tmp_path / "refine.usdc", *FLAGS, "--refine", "2")
    assert code == 2 and "attribute </World/Heavy>.layeredGround:conserve = true: refinement" \
                         in one_error_line(err), err


def test_a_group_s_own_values_stand_for_its_gprims_and_the_nearest_wins(tmp_path):
    inp = shot(tmp_path / "group" / "shot.usda")
    st = Usd.Stage.Open(str(inp))
    world = st.GetPrimAtPath("/World")
    world.AddAppliedSchema("LayeredGroundColliderAPI")
    world.CreateAttribute("layeredGround:displacementScale", FLOAT).Set(0.0)
    world.CreateAttribute("layeredGround:compression", FLOAT).Set(0.5)
    light = st.GetPrimAtPath("/World/Light")
    light.AddAppliedSchema("LayeredGroundColliderAPI")
    light.CreateAttribute("layeredGround:displacementScale", FLOAT).Set(3.0)
    st.Save()
    from usd_layered_ground.shot.read import read_input

    got = read_input(str(inp), ParamSources(above=[("test", GRID)])).collider_rules
    assert got == {"/World/Heavy": {"compression": 0.5, "displacementScale": 0.0},
                   "/World/Light": {"compression": 0.5, "displacementScale": 3.0}}


def test_init_does_not_author_them(tmp_path):
    inp = shot(tmp_path / "in" / "shot.usda", {"Heavy": {"displacementScale": 0.5}})
    code, err = cli("init", inp, tmp_path / "shot.usda")
    assert code == 0, err
    layer = Sdf.Layer.FindOrOpen(str(tmp_path / "shot.usda"))
    for name in ("Heavy", "Light"):
        spec = layer.GetPrimAtPath(f"/World/{name}")
        assert [p.name for p in spec.properties] == ["layeredGround:enabled"]
    # the input's own value still composes through init's stage
    st = Usd.Stage.Open(str(tmp_path / "shot.usda"))
    assert st.GetPrimAtPath("/World/Heavy").GetAttribute("layeredGround:displacementScale").Get() == 0.5


def test_edits_refuses_a_re_bake_whose_own_values_changed(tmp_path):
    inp = shot(tmp_path / "e" / "shot.usda", {"Heavy": {"displacementScale": 1.0}})
    out, edits = tmp_path / "e.usdc", tmp_path / "edits.usda"
    assert cli("bake", inp, out, *FLAGS)[0] == 0
    assert A.fill_edits(str(out), str(edits), 8, (SPOTS["Heavy"], 0.0), 0.2) > 0
    code, err = cli("bake", inp, out, *FLAGS, "--edits", edits)  # the same settings: re-baked
    assert code == 0, err
    for i, own in enumerate(({"displacementScale": 1.5}, {})):
        st = Usd.Stage.Open(str(inp))
        attr = st.GetPrimAtPath("/World/Heavy").GetAttribute("layeredGround:displacementScale")
        attr.Set(1.5) if own else attr.Clear()
        st.Save()
        before = out.read_bytes()
        code, err = cli("bake", inp, out, *FLAGS, "--edits", edits)
        now = "1.5" if own else "none"
        assert code == 2 and one_error_line(err) == (
            f"usdlayer: error: @{out}@ is not this bake of @{inp}@: it was baked with "
            f"</World/Heavy>.layeredGround:displacementScale = 1, not {now} (a collider's own rule "
            f"parameters are part of the bake's settings): bake it again"), err
        assert out.read_bytes() == before


def test_each_contact_of_a_deforming_collider_takes_its_collider_s_own_values(tmp_path):
    """A walking mesh touches the ground at a heel and a toe, two contacts with motions of their
    own (core.contact): both take the walker's own scale 0, so nothing rises anywhere."""
    from ..core.test_contacts import _walker

    inp = _walker(tmp_path / "in.usda")
    bake(inp, tmp_path / "free.usdc")
    st = Usd.Stage.Open(str(inp))
    prim = st.GetPrimAtPath("/World/Walker")
    prim.AddAppliedSchema("LayeredGroundColliderAPI")
    prim.CreateAttribute("layeredGround:displacementScale", FLOAT).Set(0.0)
    st.Save()
    report = bake(inp, tmp_path / "own.usdc")
    assert {"/World/Walker (contact 1)", "/World/Walker (contact 2)"} <= set(report.frames[5].cases)
    assert top(tmp_path / "free.usdc").max() > 0.01 and top(tmp_path / "own.usdc").max() == 0.0
