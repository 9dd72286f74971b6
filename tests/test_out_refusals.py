"""Refusals of the file a command writes: an OUT that is a directory is said at once."""

from __future__ import annotations

import pytest

from .test_faults import FAST, cli, one_error_line


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_an_out_that_is_a_directory_is_said_at_once(sample, tmp_path, overwrite):
    inp = sample("ball_drop")
    (tmp_path / "d.usdc").mkdir()
    (tmp_path / "r.json").mkdir()
    (tmp_path / "img.png").mkdir()
    cases = [("bake", inp, tmp_path / "d.usdc", *FAST),
             ("init", inp, tmp_path / "d.usdc"),
             ("merge", tmp_path / "d.usdc"),  # no region file beside it either
             ("bake", inp, tmp_path / "o.usdc", "--report", tmp_path / "r.json", *FAST),
             ("merge", tmp_path / "m.usdc", "--report", tmp_path / "r.json")]
    for case in cases:
        code, err = cli(*case, *overwrite)
        assert code == 2, (case, err)
        line = one_error_line(err)
        assert "is a directory" in line and "exists" not in line, (case, line)
        assert ("d.usdc@" in line) or ("r.json@" in line), (case, line)
    assert not (tmp_path / "o.usdc").exists()
    bake = tmp_path / "b.usdc"
    assert cli("bake", inp, bake, *FAST)[0] == 0
    code, err = cli("preview", bake, "--frame", "1", "--top", "-o", tmp_path / "img.png")
    assert code == 2 and "img.png@ is a directory" in one_error_line(err), err

