"""A third-party checker on every sample's bake: NVIDIA's usd-validation-nvidia
(pinned in the test extra), built on usd-core's ComplianceChecker, run with
its default rules, none disabled, as ``python -m usd_validation_nvidia OUT``
runs them.

Every shot in samples/ is baked (on the goldens' small grid, every frame) and
the checker must find no failure and no error (an error is a rule that could
not run) in the stage the bake makes: its own layer, the sample it composes
and the sample's crate caches. The warnings left are the ones the README's
output contract explains (an expected list, so a new kind is seen here).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import usd_validation_nvidia as nv

from ..conftest import SAMPLES, run_bake
from ..goldens import PARAMS

#: Layers in samples/ that are not shots: the artist's edits layer over the
#: bake ball_revisit.usdc (it is checked through the re-bake that reads it).
NOT_SHOTS = {"ball_revisit_edits"}
SHOTS = sorted(p.stem for p in SAMPLES.glob("*.usda") if p.stem not in NOT_SHOTS)
#: The warnings a bake still gets, rule -> what it is said of (README, "What a bake writes").
EXPECTED_WARNINGS = {
    "IndexedPrimvarChecker": ("primvars:normals", "primvars:displayOpacity"),
    "DefaultPrimChecker": ("/World",),
}


def _issues(path: Path):
    results = nv.ValidationEngine().validate(str(path))
    return list(results.issues())


def _said(issue) -> str:
    at = getattr(issue.at, "path", None) or getattr(issue.at, "identifier", None) or issue.at
    return f"{issue.rule.__name__}: {issue.message} at {at}"


def _bad(issues):
    return [_said(i) for i in issues if i.severity in (nv.IssueSeverity.FAILURE, nv.IssueSeverity.ERROR)]


def _unexpected_warnings(issues):
    out = []
    for i in issues:
        if i.severity is not nv.IssueSeverity.WARNING:
            continue
        said_of = EXPECTED_WARNINGS.get(i.rule.__name__)
        if said_of is None or not any(s in _said(i) for s in said_of):
            out.append(_said(i))
    return out


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A copy of samples/ (the shots with their caches and images beside them)."""
    d = tmp_path_factory.mktemp("nvcheck") / "samples"
    shutil.copytree(SAMPLES, d, ignore=shutil.ignore_patterns("*.py", "__pycache__", "*.md"))
    return d


def test_every_layer_in_samples_is_a_shot_or_named_here():
    assert SHOTS and NOT_SHOTS <= {p.stem for p in SAMPLES.glob("*.usda")}


@pytest.mark.parametrize("name", SHOTS)
def test_the_checker_finds_no_failure_in_a_sample_s_bake(name, folder):
    out = folder / f"{name}.nvcheck.usdc"
    run_bake(folder / f"{name}.usda", out, **PARAMS)
    issues = _issues(out)
    assert _bad(issues) == []
    assert _unexpected_warnings(issues) == []
    # the checker did look: the bake's own tiles are what it warns of
    assert any(i.rule is nv.IndexedPrimvarChecker for i in issues)


def test_the_checker_finds_no_failure_in_the_re_bake_with_the_sample_edits(folder):
    """ball_revisit_edits.usda was made over the default-grid bake ball_revisit.usdc beside it."""
    from usd_layered_ground.baking.baker import BakeRequest, bake
    from usd_layered_ground.params import ParamSources

    shot, out = folder / "ball_revisit.usda", folder / "ball_revisit.usdc"
    bake(BakeRequest(str(shot), str(out), ParamSources(), overwrite=True))
    report = bake(BakeRequest(str(shot), str(out), ParamSources(), overwrite=True,
                              edits=str(folder / "ball_revisit_edits.usda")))
    assert report.frames, "the re-bake baked frames"
    issues = _issues(out)
    assert _bad(issues) == []
    assert _unexpected_warnings(issues) == []
