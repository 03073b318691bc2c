"""Commands whose output is two files write both or neither: `import-legacy` (site file +
weights) and `site-init --sim-template` (world + site file). A disk that filled on the second
file used to leave the first in place, and the retry then refused it without --force."""

from __future__ import annotations

import errno
import json
import os
import pickle
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from fieldnav.core.errors import FieldnavError
from fieldnav.core.files import atomic_write_all
from tests.helpers import command_app
from tests.test_legacy import make_legacy


class FullDisk:
    """While armed, an fsync of the file being written for ``name`` fails as a full disk
    would (its temporary file is named after it); every other fsync succeeds."""

    def __init__(self) -> None:
        self.armed = True
        self.name = ""

    def fsync(self, fd: int) -> None:
        if self.armed and self.name and self.name in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, "No space left on device")
        _REAL_FSYNC(fd)


_REAL_FSYNC = os.fsync


@pytest.fixture
def full_disk(monkeypatch: pytest.MonkeyPatch) -> FullDisk:
    disk = FullDisk()
    monkeypatch.setattr("fieldnav.core.files.os.fsync", disk.fsync)
    return disk


def _app() -> typer.Typer:
    from fieldnav.app.commands.core import register

    app: typer.Typer = command_app(register)
    return app


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())} if d.exists() else {}


def test_atomic_write_all_leaves_the_old_files_and_no_temporary(
        tmp_path: Path, full_disk: FullDisk) -> None:
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_bytes(b"old a")
    full_disk.name = "b.txt"
    with pytest.raises(FieldnavError, match=r"b\.txt: cannot be written: no space left"):
        atomic_write_all([(a, b"new a"), (b, b"new b")])
    assert _files(tmp_path) == {"a.txt": b"old a"}  # a not replaced by its new data alone
    full_disk.armed = False
    atomic_write_all([(a, b"new a"), (b, b"new b")])
    assert _files(tmp_path) == {"a.txt": b"new a", "b.txt": b"new b"}


def test_import_legacy_on_a_full_disk_leaves_no_site_file_and_the_retry_works(
        tmp_path: Path, full_disk: FullDisk) -> None:
    pkl = tmp_path / "wp_12.pkl"
    pkl.write_bytes(pickle.dumps(make_legacy(rows=5, cols=5), protocol=4))
    out = tmp_path / "imp"
    full_disk.name = "wp_12.weights.npz"  # the second file of the two
    args = ["import-legacy", str(pkl), "--out", str(out), "--name", "legacy-test"]
    res = CliRunner().invoke(_app(), args)
    assert isinstance(res.exception, FieldnavError)
    assert "wp_12.weights.npz: cannot be written: no space left on the device" in str(
        res.exception)
    assert _files(out) == {}  # the site file is not left without its weights
    full_disk.armed = False
    res = CliRunner().invoke(_app(), args)
    assert res.exit_code == 0, res.output
    assert set(_files(out)) == {"legacy-test.yaml", "wp_12.weights.npz"}


def test_site_init_with_a_world_on_a_full_disk_leaves_neither_and_the_retry_works(
        tmp_path: Path, full_disk: FullDisk) -> None:
    target = tmp_path / "zz.yaml"
    full_disk.name = ".zz.yaml."  # the site file, written after its world
    args = ["site-init", "zz", "--datum", "33.6459,-117.8427", "--rows", "7", "--cols", "7",
            "--spacing", "4.7", "--sim-template", "university-hills", "--out", str(target)]
    res = CliRunner().invoke(_app(), args)
    assert isinstance(res.exception, FieldnavError)
    assert "zz.yaml: cannot be written: no space left on the device" in str(res.exception)
    assert _files(tmp_path) == {}  # no world without its site file
    full_disk.armed = False
    res = CliRunner().invoke(_app(), args)
    assert res.exit_code == 0, res.output
    assert set(_files(tmp_path)) == {"zz.yaml", "zz.sim.yaml"}


def test_analyze_out_that_cannot_be_written_leaves_the_earlier_run_whole(
        tmp_path: Path, full_disk: FullDisk) -> None:
    """A failed `analyze --out` removed the earlier run's analysis.json and wrote a marker
    saying it was stopped, even when it failed before writing anything."""
    from tests.conftest import SITES

    out = tmp_path / "an"
    args = ["analyze", str(SITES / "aldrich-park.yaml"), "--out", str(out)]
    full_disk.armed = False
    res = CliRunner().invoke(_app(), args)
    assert res.exit_code == 0, res.output
    before = _files(out)
    assert set(before) == {"analysis.json", "distributions.png", "example-paths.png",
                           "weights.png"}
    full_disk.armed, full_disk.name = True, "example-paths.png"  # the disk fills
    again = [*args, "--min-separation", "5"]
    res = CliRunner().invoke(_app(), again)
    assert isinstance(res.exception, FieldnavError)
    assert "example-paths.png: cannot be written: no space left" in str(res.exception)
    assert _files(out) == before
    full_disk.armed = False
    (out / "weights.png").unlink()
    (out / "weights.png").mkdir()  # something in the way
    res = CliRunner().invoke(_app(), again)
    assert isinstance(res.exception, FieldnavError)
    assert "weights.png: cannot be written: it is a directory" in str(res.exception)
    assert sorted(p.name for p in out.iterdir()) == sorted(before)  # no INCOMPLETE, no temp
    assert (out / "analysis.json").read_bytes() == before["analysis.json"]
    (out / "weights.png").rmdir()
    res = CliRunner().invoke(_app(), again)
    assert res.exit_code == 0, res.output
    assert json.loads((out / "analysis.json").read_text())["min_separation"] == 5


def test_analyze_interrupted_while_renaming_leaves_its_marker(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The one step that can mix two runs' figures, renaming them into place, is marked."""
    from tests.conftest import SITES

    out = tmp_path / "an"
    real, renamed = os.replace, []

    def replace(src: str, dst: str) -> None:
        if Path(dst).parent == out and Path(dst).name != "INCOMPLETE":
            renamed.append(dst)
            if len(renamed) == 2:
                raise KeyboardInterrupt  # Ctrl-C between two renames
        real(src, dst)

    monkeypatch.setattr("fieldnav.core.files.os.replace", replace)
    res = CliRunner().invoke(_app(), ["analyze", str(SITES / "aldrich-park.yaml"), "--out",
                                      str(out)])
    assert res.exit_code == 130  # typer's answer to an interrupt
    names = sorted(p.name for p in out.iterdir())
    assert names == ["INCOMPLETE", "weights.png"]  # no analysis.json, no temporary
    assert "stopped while it replaced the files" in (out / "INCOMPLETE").read_text()
