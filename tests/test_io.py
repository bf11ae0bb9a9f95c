"""Result files: atomic writes, a command's output directory, writability before compute."""

import json
import os

import matplotlib
import numpy as np
import pytest

from jaxsense import _io

matplotlib.use("Agg")


def leftovers(directory):
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def test_an_interrupted_write_keeps_the_old_file_whole(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    _io.write_text(target, "old, complete\n")

    def interrupted(fd):
        raise KeyboardInterrupt  # Ctrl-C after the bytes went out, before the rename

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _io.write_text(target, "new, " * 10_000)
    assert target.read_text() == "old, complete\n"
    assert leftovers(tmp_path) == []  # the temporary file is removed
    monkeypatch.undo()
    _io.write_text(target, "new\n")
    assert target.read_text() == "new\n" and leftovers(tmp_path) == []


def test_output_writes_every_kind_of_file_and_cleans_its_parts(tmp_path):
    import matplotlib.pyplot as plt

    out = _io.Output(tmp_path / "run")
    out.json("a.json", {"x": [1.0, 2.0]})
    out.text("a.md", "| a |\n")
    out.npz("a.npz", {"times": np.arange(3.0)})
    fig, _ = plt.subplots()
    out.figures({"a.png": fig})
    assert json.loads((out.directory / "a.json").read_text()) == {"x": [1.0, 2.0]}
    assert (out.directory / "a.md").read_text() == "| a |\n"
    np.testing.assert_array_equal(np.load(out.directory / "a.npz")["times"], np.arange(3.0))
    assert (out.directory / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)  # closed once written
    (out.parts / "chunk").mkdir(parents=True)
    out.finish()
    assert not out.parts.exists()


def test_an_output_that_keeps_no_parts_leaves_a_parts_directory_alone(tmp_path):
    # `simulate --output DIR/x.json` writes into a user's directory: its .parts is not ours.
    (tmp_path / _io.PARTS).mkdir()
    out = _io.Output(tmp_path, resumable=False)
    assert out.parts is None
    out.finish()
    assert (tmp_path / _io.PARTS).is_dir()


def test_unwritable_outputs_are_refused_before_any_compute(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(ValueError, match=r"--out=.*afile is invalid: it exists and is not a"):
        _io.check_writable_directory("--out", afile)
    with pytest.raises(ValueError, match=r"is not a directory"):
        _io.check_writable_directory("--out", afile / "below")
    _io.check_writable_directory("--out", tmp_path / "new")  # creatable: fine
    assert not (tmp_path / "new").exists()  # and nothing was created by the check
    # Only the last part is created: a missing parent is refused, and named.
    with pytest.raises(ValueError, match=r"--out=.*deeper is invalid: its parent .*new does not"):
        _io.check_writable_directory("--out", tmp_path / "new" / "deeper")
    _io.check_writable_file("--output", tmp_path / "run.json")
    with pytest.raises(ValueError, match=r"--output=.*run.json is invalid: its directory .*new "):
        _io.check_writable_file("--output", tmp_path / "new" / "run.json")
    with pytest.raises(ValueError, match=r"--output=.*afile is invalid: it exists and is not a"):
        _io.check_writable_file("--output", afile / "run.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_results_get_the_permissions_of_any_new_file(tmp_path):
    """`mkstemp` makes its file private (0600); a result must not stay so."""
    old = os.umask(0o022)
    try:
        _io.write_text(tmp_path / "a.json", "{}\n")
        assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
        os.umask(0o077)
        _io.write_text(tmp_path / "b.json", "{}\n")
        assert (tmp_path / "b.json").stat().st_mode & 0o777 == 0o600
    finally:
        os.umask(old)
