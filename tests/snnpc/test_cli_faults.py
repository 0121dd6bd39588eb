"""Ordinary faults of the command line: one line on stderr naming the file, exit 2, nothing written.

Every fault here is met before the run's first stage, so these tests take seconds.
"""

import errno
import json
import os
import pathlib

import pytest

from snnpc import pipeline
from snnpc.cli import main
from snnpc.runfolder import LOCK_FILE, MANIFEST_FILE, open_run_folder, write_artifact
from tests.snnpc.helpers import READ_ONLY_REASON, read_only_is_enforced

QUICK = ["reproduce", "--quick", "--no-progress"]


@pytest.fixture
def no_work(monkeypatch):
    """Make the run's first stage fail the test: the fault must come before any work."""

    def demonstrations(*args, **kwargs):
        raise AssertionError("the run started its work")

    monkeypatch.setattr("snnpc.stages.demonstrations.demonstrations", demonstrations)


@pytest.fixture
def quick_run(tmp_path):
    """A run folder of ``reproduce --quick``'s settings, with a cached demos file."""
    with open_run_folder(tmp_path / "run", pipeline.Settings.quick().to_dict()) as run:
        write_artifact(run, run / "demos.npz",
                       lambda tmp: pathlib.Path(tmp).write_bytes(b"x" * 999))
    return run


def listing(folder):
    """Every file under ``folder`` with its content."""
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def one_line(err):
    """The single line of ``err`` (stderr), asserted to be one."""
    assert err.count("\n") == 1, err
    return err


def test_out_that_is_a_file(tmp_path, capsys, no_work):
    out = tmp_path / "results.txt"
    out.write_text("mine")
    assert main([*QUICK, "--out", str(out)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"snnpc reproduce: {out} is a file, not a run folder; choose another --out" in err
    assert os.listdir(tmp_path) == ["results.txt"] and out.read_text() == "mine"


def test_out_under_a_file(tmp_path, capsys, no_work):
    (tmp_path / "results.txt").write_text("mine")
    out = tmp_path / "results.txt" / "run"
    assert main([*QUICK, "--out", str(out)]) == 2
    assert f"cannot create {out}" in one_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == ["results.txt"]


@pytest.mark.skipif(not read_only_is_enforced(), reason=READ_ONLY_REASON)
def test_read_only_run_folder(quick_run, capsys, no_work):
    before = listing(quick_run)
    quick_run.chmod(0o555)
    try:
        assert main([*QUICK, "--out", str(quick_run)]) == 2
    finally:
        quick_run.chmod(0o755)
    assert f"cannot write to {quick_run}" in one_line(capsys.readouterr().err)
    assert listing(quick_run) == before


def test_read_only_run_folder_simulated(quick_run, capsys, no_work, monkeypatch):
    """As the test above, for root: the OS refuses to create the lock file (EACCES)."""
    real_open = os.open

    def refusing_open(path, flags, *args, **kwargs):
        if os.fspath(path).endswith(LOCK_FILE) and flags & os.O_CREAT:
            raise PermissionError(errno.EACCES, "Permission denied", os.fspath(path))
        return real_open(path, flags, *args, **kwargs)

    before = listing(quick_run)
    monkeypatch.setattr(os, "open", refusing_open)
    assert main([*QUICK, "--out", str(quick_run)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"cannot write to {quick_run} (Permission denied); make it writable" in err
    assert listing(quick_run) == before


@pytest.mark.parametrize(("name", "damage", "message"), [
    ("settings.json", b'{"seed": ', "settings.json is malformed"),
    (MANIFEST_FILE, b'{"sha256": {', "checksums.json is malformed"),
    ("demos.npz", None, "demos.npz is corrupt"),
])
def test_malformed_or_corrupt_run_file(quick_run, capsys, name, damage, message):
    path = quick_run / name
    if damage is None:  # one flipped bit
        data = bytearray(path.read_bytes())
        data[500] ^= 1
        damage = bytes(data)
    path.write_bytes(damage)
    before = listing(quick_run)
    assert main([*QUICK, "--out", str(quick_run)]) == 2
    err = one_line(capsys.readouterr().err)
    assert str(path) in err and message in err and "--force" in err
    assert listing(quick_run) == before


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_run_folder_in_use_by_a_live_process(held_run, capsys, no_work, force):
    folder, holder = held_run
    before = listing(folder)
    assert main([*QUICK, *force, "--out", str(folder)]) == 2
    err = one_line(capsys.readouterr().err)
    assert f"{folder} is in use by another snnpc run (pid {holder.pid} on host" in err
    assert listing(folder) == before
    assert json.loads((folder / "settings.json").read_text()) == {"holder": True}


def test_demos_out_under_a_file_fails_before_collecting(tmp_path, capsys, monkeypatch):
    from snnpc.commands import demos

    def collect(*args, **kwargs):
        raise AssertionError("the demonstrations were collected")

    monkeypatch.setattr(demos.quadrotor, "collect_demonstrations", collect)
    (tmp_path / "file").write_text("mine")
    out = tmp_path / "file" / "demos.npz"
    assert main(["demos", "--out", str(out), "--conditions", "1"]) == 2
    assert f"snnpc demos: cannot write to {out.parent}" in one_line(capsys.readouterr().err)
    assert main(["demos", "--out", str(tmp_path), "--conditions", "1"]) == 2
    assert "is a folder; give the dataset file" in one_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == ["file"]


@pytest.mark.slow
def test_a_corrupt_model_of_a_finished_run_is_refused_until_deleted(tmp_path, capsys):
    """The issue's case: a flipped bit in RSNN.pt was evaluated, a truncated one an OSError."""
    out = tmp_path / "run"
    assert main([*QUICK, "--out", str(out)]) == 0
    methods = json.loads((out / "results.json").read_text())["methods"]
    model = out / "models" / "seed0" / "RSNN.pt"
    intact = bytearray(model.read_bytes())
    flipped = intact.copy()
    flipped[len(flipped) // 2] ^= 0x01
    for damaged in (flipped, intact[:len(intact) // 2]):
        model.write_bytes(bytes(damaged))
        capsys.readouterr()
        assert main([*QUICK, "--out", str(out)]) == 2
        err = one_line(capsys.readouterr().err)
        assert f"{model} is corrupt" in err and "delete it to recompute it" in err
    model.unlink()
    assert main([*QUICK, "--out", str(out)]) == 0
    assert model.exists()
    assert json.loads((out / "results.json").read_text())["methods"] == methods
