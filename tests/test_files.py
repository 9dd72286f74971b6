"""The one atomic writer (usd_layered_ground.files.atomic_write): whole or not at all."""

from __future__ import annotations

import os
import stat

import pytest

from usd_layered_ground.files import atomic_write


def test_the_file_appears_whole_under_its_name_with_the_usual_permissions(tmp_path):
    out = tmp_path / "report.json"
    out.write_text("old")
    with atomic_write(out) as tmp:
        name = os.path.basename(tmp)
        assert name.startswith(".report.") and name.endswith(".json") and os.path.dirname(tmp) == str(tmp_path)
        with open(tmp, "w") as fh:
            fh.write("new")
        assert out.read_text() == "old"  # not before the block ends
    assert out.read_text() == "new" and sorted(os.listdir(tmp_path)) == ["report.json"]
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600


@pytest.mark.parametrize("temp", [None, "out.partial.usda"])
def test_a_failure_leaves_the_old_file_and_no_temporary_one(tmp_path, temp):
    out = tmp_path / "out.usda"
    out.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(out, temp=None if temp is None else tmp_path / temp) as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise KeyboardInterrupt
    assert out.read_text() == "old" and sorted(os.listdir(tmp_path)) == ["out.usda"]


def test_a_given_temporary_name_is_the_one_written(tmp_path):
    out, partial = tmp_path / "shot.usda", tmp_path / "shot.partial.usda"
    with atomic_write(out, temp=partial) as tmp:
        assert tmp == str(partial) and not partial.exists()  # left to the block to create
        partial.write_text("#usda 1.0\n")
    assert out.read_text() == "#usda 1.0\n" and not partial.exists()


def test_a_rename_that_fails_removes_the_temporary_file(tmp_path):
    out = tmp_path / "folder"
    out.mkdir()
    (out / "x").write_text("a file in the way: a folder that is not empty cannot be replaced")
    with pytest.raises(OSError):
        with atomic_write(out) as tmp:
            with open(tmp, "w") as fh:
                fh.write("data")
    assert sorted(os.listdir(tmp_path)) == ["folder"]
