"""Run folders: settings guard, resume, force, atomic writes, checksums, the lock, access faults."""

import hashlib
import json
import os
import pathlib
import socket
import subprocess
import sys

import pytest

from snnpc.runfolder import (
    LOCK_FILE,
    MANIFEST_FILE,
    ArtifactError,
    FolderAccessError,
    RunFolderError,
    RunFolderLockedError,
    check_writable_folder,
    has_artifact,
    open_run_folder,
    write_artifact,
    write_atomic,
    write_json_artifact,
    write_json_atomic,
)
from tests.snnpc.helpers import READ_ONLY_REASON, read_only_is_enforced


def opened(path, settings, force=False):
    """Open the run folder and close it at once (its lock released); return its path."""
    with open_run_folder(path, settings, force=force) as run:
        return run


def exited_pid():
    """The pid of a process that has exited (a stale lock's owner)."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def flip_bit(path, offset=None):
    """Flip one bit of the file at ``path`` (in its middle unless ``offset`` is given)."""
    data = bytearray(path.read_bytes())
    offset = len(data) // 2 if offset is None else offset
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


# -- settings, resume, force -------------------------------------------------------------------


def test_new_folder_gets_settings(tmp_path):
    run = opened(tmp_path / "run", {"seed": 1, "sizes": (20, 15)})
    assert json.loads((run / "settings.json").read_text()) == {"seed": 1, "sizes": [20, 15]}


def test_same_settings_resume_and_keep_files(tmp_path):
    run = opened(tmp_path / "run", {"seed": 1})
    (run / "demos.npz").write_text("cached")
    assert opened(tmp_path / "run", {"seed": 1}) == run
    assert (run / "demos.npz").read_text() == "cached"


def test_other_settings_are_refused_unless_forced(tmp_path):
    run = opened(tmp_path / "run", {"seed": 1, "epochs": 15})
    write_json_artifact(run, run / "models" / "seed0" / "histories.json", {})
    with pytest.raises(RunFolderError, match="epochs"):
        opened(run, {"seed": 1, "epochs": 5})
    assert (run / "models").exists()
    opened(run, {"seed": 1, "epochs": 5}, force=True)
    assert os.listdir(run) == ["settings.json"]
    assert json.loads((run / "settings.json").read_text())["epochs"] == 5


def test_a_run_from_before_a_setting_existed_resumes_only_at_its_earlier_value(tmp_path):
    run = opened(tmp_path / "run", {"seed": 1})  # written before "schedule" existed
    (run / "demos.npz").write_text("cached")
    missing_as = {"seed": 0, "schedule": "constant", "other": 3}
    with pytest.raises(RunFolderError, match=r"other settings \(schedule\)"):
        with open_run_folder(run, {"seed": 1, "schedule": "cosine"}, missing_as=missing_as):
            pass
    assert json.loads((run / "settings.json").read_text()) == {"seed": 1}
    with open_run_folder(run, {"seed": 1, "schedule": "constant"}, missing_as=missing_as):
        pass
    assert (run / "demos.npz").read_text() == "cached"
    # The missing key is recorded; a key the settings do not have ("other") is not added.
    assert json.loads((run / "settings.json").read_text()) == {"seed": 1,
                                                               "schedule": "constant"}
    with pytest.raises(RunFolderError, match=r"other settings \(seed\)"):  # saved keys count
        with open_run_folder(run, {"seed": 0, "schedule": "constant"}, missing_as=missing_as):
            pass


def test_nested_settings_are_completed_key_by_key(tmp_path):
    run = opened(tmp_path / "grid", {"seeds": [0], "task": {"epochs": 5}})  # a grid's layout
    missing_as = {"task": {"schedule": "constant"}}
    with pytest.raises(RunFolderError, match=r"other settings \(task\)"):
        with open_run_folder(run, {"seeds": [0], "task": {"epochs": 5, "schedule": "cosine"}},
                             missing_as=missing_as):
            pass
    settings = {"seeds": [0], "task": {"epochs": 5, "schedule": "constant"}}
    with open_run_folder(run, settings, missing_as=missing_as):
        pass
    assert json.loads((run / "settings.json").read_text()) == settings


@pytest.mark.parametrize("force", [False, True])
def test_a_folder_that_is_not_a_run_is_refused_even_with_force(tmp_path, force):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="not a run folder"):
        opened(tmp_path, {"seed": 0}, force=force)
    assert os.listdir(tmp_path) == ["notes.txt"]
    assert (tmp_path / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("text", ['{"seed": ', "[1, 2]", "\xff"])
def test_malformed_settings_are_named_and_nothing_is_written(tmp_path, text):
    run = opened(tmp_path / "run", {"seed": 1})
    (run / "settings.json").write_text(text, encoding="latin-1")
    with pytest.raises(ArtifactError, match=r"settings\.json is malformed.*--force"):
        opened(run, {"seed": 1})
    assert os.listdir(run) == ["settings.json"]


def test_force_replaces_malformed_settings(tmp_path):
    run = opened(tmp_path / "run", {"seed": 1})
    (run / "settings.json").write_text('{"seed": ')
    opened(run, {"seed": 2}, force=True)
    assert json.loads((run / "settings.json").read_text()) == {"seed": 2}


# -- atomic writes -----------------------------------------------------------------------------


def test_json_is_strict_with_nulls_for_undefined_values(tmp_path):
    write_json_atomic(tmp_path / "r.json", {"entropy": float("nan"), "rates": [0.5, float("inf")]})
    text = (tmp_path / "r.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"entropy": None, "rates": [0.5, None]}


def test_failed_write_leaves_old_file_and_no_temporaries(tmp_path):
    path = tmp_path / "results.json"
    write_json_atomic(path, {"a": 1})

    def broken(tmp):
        pathlib.Path(tmp).write_text('{"a": ')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(path, broken)
    assert json.loads(path.read_text()) == {"a": 1}
    assert os.listdir(tmp_path) == ["results.json"]


# -- checksummed artifacts ---------------------------------------------------------------------


def write_bytes_artifact(run, path, data):
    write_artifact(run, path, lambda tmp: pathlib.Path(tmp).write_bytes(data))


def test_artifact_checksum_is_recorded_and_checked(tmp_path):
    path = tmp_path / "models" / "seed0" / "RSNN.pt"
    assert not has_artifact(tmp_path, path)
    write_bytes_artifact(tmp_path, path, b"weights" * 100)
    manifest = json.loads((tmp_path / MANIFEST_FILE).read_text())
    assert manifest == {"sha256": {"models/seed0/RSNN.pt":
                                   hashlib.sha256(b"weights" * 100).hexdigest()}}
    assert has_artifact(tmp_path, path)
    write_json_artifact(tmp_path, tmp_path / "h.json", {"loss": [1.0, float("nan")]})
    assert has_artifact(tmp_path, tmp_path / "h.json") and has_artifact(tmp_path, path)
    assert json.loads((tmp_path / "h.json").read_text()) == {"loss": [1.0, None]}


@pytest.mark.parametrize("damage", ["flip", "truncate", "rewrite"])
def test_a_changed_artifact_is_an_error_naming_the_file_and_the_way_out(tmp_path, damage):
    path = tmp_path / "models" / "seed0" / "RSNN.pt"
    write_bytes_artifact(tmp_path, path, bytes(range(256)) * 40)
    if damage == "flip":
        flip_bit(path)
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:1000])
    else:
        write_atomic(path, lambda tmp: pathlib.Path(tmp).write_text('{"rollouts": ['))
    with pytest.raises(ArtifactError, match=r"RSNN\.pt is corrupt") as error:
        has_artifact(tmp_path, path)
    assert str(path) in str(error.value)
    assert "delete it to recompute it" in str(error.value) and "--force" in str(error.value)


def test_an_artifact_without_a_recorded_checksum_is_an_error(tmp_path):
    write_bytes_artifact(tmp_path, tmp_path / "demos.npz", b"demos")
    (tmp_path / "evaluation").mkdir()
    (tmp_path / "evaluation" / "MLP.json").write_text('{"rollouts": []}')  # not by write_artifact
    with pytest.raises(ArtifactError, match=r"MLP\.json has no checksum.*--force"):
        has_artifact(tmp_path, tmp_path / "evaluation" / "MLP.json")


def test_an_unreadable_artifact_is_an_error_naming_it(tmp_path):
    path = tmp_path / "demos.npz"
    write_bytes_artifact(tmp_path, path, b"demos")
    path.unlink()
    path.mkdir()  # a folder in the file's place: it cannot be read as a file
    with pytest.raises(ArtifactError, match=r"cannot read .*demos\.npz.*--force"):
        has_artifact(tmp_path, path)


@pytest.mark.skipif(not read_only_is_enforced(), reason=READ_ONLY_REASON)
def test_an_artifact_without_read_permission_is_an_error_naming_it(tmp_path):
    path = tmp_path / "demos.npz"
    write_bytes_artifact(tmp_path, path, b"demos")
    path.chmod(0)
    try:
        with pytest.raises(ArtifactError, match=r"cannot read .*demos\.npz \(Permission denied"):
            has_artifact(tmp_path, path)
    finally:
        path.chmod(0o644)


@pytest.mark.parametrize("text", ['{"sha256": ', '{"sha256": [1]}', "[]"])
def test_a_malformed_manifest_is_an_error_naming_it(tmp_path, text):
    write_bytes_artifact(tmp_path, tmp_path / "demos.npz", b"demos")
    (tmp_path / MANIFEST_FILE).write_text(text)
    with pytest.raises(ArtifactError, match=r"checksums\.json is malformed.*--force"):
        has_artifact(tmp_path, tmp_path / "demos.npz")


def test_an_interrupted_artifact_write_leaves_no_file_to_reuse(tmp_path):
    path = tmp_path / "demos.npz"

    def broken(tmp):
        pathlib.Path(tmp).write_bytes(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_artifact(tmp_path, path, broken)
    assert os.listdir(tmp_path) == []
    assert not has_artifact(tmp_path, path)


def test_a_rewritten_artifact_gets_its_new_checksum(tmp_path):
    path = tmp_path / "demos.npz"
    write_bytes_artifact(tmp_path, path, b"first")
    write_bytes_artifact(tmp_path, path, b"second")
    assert has_artifact(tmp_path, path) and path.read_bytes() == b"second"


# -- the lock ----------------------------------------------------------------------------------


def test_the_lock_names_its_owner_while_held_and_is_gone_after(tmp_path):
    with open_run_folder(tmp_path / "run", {"seed": 1}) as run:
        owner = json.loads((run / LOCK_FILE).read_text())
        assert owner == {"pid": os.getpid(), "host": socket.gethostname()}
    assert not (run / LOCK_FILE).exists()


def test_the_lock_is_released_on_an_exception(tmp_path):
    with pytest.raises(RuntimeError, match="boom"), open_run_folder(tmp_path / "run", {"seed": 1}):
        raise RuntimeError("boom")
    assert os.listdir(tmp_path / "run") == ["settings.json"]
    opened(tmp_path / "run", {"seed": 1})


def test_a_second_opening_in_the_same_process_is_refused(tmp_path):
    with open_run_folder(tmp_path / "run", {"seed": 1}):
        with pytest.raises(RunFolderLockedError, match=f"pid {os.getpid()} on host"):
            opened(tmp_path / "run", {"seed": 1})
        assert (tmp_path / "run" / LOCK_FILE).exists()  # the refused opening left it alone


@pytest.mark.parametrize("force", [False, True])
def test_a_run_held_by_a_live_process_is_refused_and_nothing_deleted(held_run, force):
    folder, holder = held_run
    before = sorted(os.listdir(folder))
    with pytest.raises(RunFolderLockedError, match=f"in use by another snnpc run \\(pid "
                                                   f"{holder.pid} on host"):
        opened(folder, {"other": True}, force=force)
    assert sorted(os.listdir(folder)) == before
    assert (folder / "marker.txt").read_text() == "the holder's work"
    assert json.loads((folder / "settings.json").read_text()) == {"holder": True}


def test_the_lock_is_free_again_when_its_live_holder_exits(held_run):
    folder, holder = held_run
    holder.communicate(timeout=60)
    assert opened(folder, {"holder": True}) == folder


@pytest.mark.parametrize("settings_written", [False, True])
def test_a_stale_lock_of_a_dead_process_is_taken_over(tmp_path, settings_written):
    folder = tmp_path / "run"
    if settings_written:
        opened(folder, {"seed": 1})
    else:
        folder.mkdir()  # killed after taking the lock, before writing the settings
    stale = {"pid": exited_pid(), "host": socket.gethostname()}
    (folder / LOCK_FILE).write_text(json.dumps(stale))
    with open_run_folder(folder, {"seed": 1}) as run:
        assert json.loads((run / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert os.listdir(folder) == ["settings.json"]


# -- access faults -----------------------------------------------------------------------------


def test_a_file_in_place_of_the_folder_is_refused(tmp_path):
    (tmp_path / "out").write_text("mine")
    with pytest.raises(FolderAccessError, match=r"out is a file, not a run folder.*--out"):
        opened(tmp_path / "out", {"seed": 1})
    with pytest.raises(FolderAccessError, match=r"cannot create .*out[/\\]run.*--out"):
        opened(tmp_path / "out" / "run", {"seed": 1})
    assert os.listdir(tmp_path) == ["out"] and (tmp_path / "out").read_text() == "mine"


@pytest.mark.skipif(not read_only_is_enforced(), reason=READ_ONLY_REASON)
def test_a_read_only_run_folder_is_refused_before_anything(tmp_path):
    run = opened(tmp_path / "run", {"seed": 1})
    run.chmod(0o555)
    try:
        with pytest.raises(FolderAccessError, match=r"cannot write to .*run.*writable"):
            opened(run, {"seed": 1})
        assert os.listdir(run) == ["settings.json"]
    finally:
        run.chmod(0o755)


def test_check_writable_folder(tmp_path):
    check_writable_folder(tmp_path / "new" / "folder")
    assert os.listdir(tmp_path / "new" / "folder") == []
    (tmp_path / "file").write_text("mine")
    with pytest.raises(FolderAccessError, match=r"cannot write to .*file.*--out"):
        check_writable_folder(tmp_path / "file" / "folder")
