"""DemoDataset: contents, modes, outcomes, flat transitions, splitting, and the versioned file
format (version 3; version 1 and 2 files, whose sides load as modes, version 1's without
outcomes)."""

import json
import os
import pathlib
import re
import struct
import subprocess
import sys
import zipfile

import numpy as np
import pytest

import gps
from gps.dataset import FORMAT_NAME, FORMAT_VERSION

MODE_NAMES = ("over", "under", "around")  # the dataset knows no system: any names


def make_dataset(lengths=(5, 3, 7), seed=0, obs_dim=4, m=2, n=3,
                 outcomes=True) -> gps.DemoDataset:
    rng = np.random.default_rng(seed)
    covariances = []
    for T in lengths:
        L = np.tril(rng.standard_normal((T, m, m))) + 2 * np.eye(m)
        covariances.append(L @ np.swapaxes(L, 1, 2))
    modes = [0, 1, -1, 2]
    return gps.DemoDataset(
        observations=[rng.standard_normal((T, obs_dim)) for T in lengths],
        actions=[rng.standard_normal((T, m)) for T in lengths],
        action_means=[rng.standard_normal((T, m)) for T in lengths],
        action_covariances=covariances,
        states=[rng.standard_normal((T + 1, n)) for T in lengths],
        condition_ids=list(range(len(lengths))),
        success=[i % 2 == 0 for i in range(len(lengths))],
        modes=[modes[i % 4] for i in range(len(lengths))], mode_names=MODE_NAMES,
        crash_reasons=[None if i % 2 == 0 else "collision" for i in range(len(lengths))],
        metadata={"env_id": "QuadrotorObstacle-v0", "env_kwargs": {"laser_beams": 40},
                  "seed": np.int64(3), "cost_weights": np.array([1.0, 0.5])},
        **(outcome_fields(lengths, rng, obs_dim) if outcomes else {}),
    )


def outcome_fields(lengths, rng, obs_dim) -> dict:
    return {"rewards": [rng.standard_normal(T) for T in lengths],
            "final_observations": rng.standard_normal((len(lengths), obs_dim)),
            "terminated": [i % 3 != 2 for i in range(len(lengths))],
            "truncated": [i % 3 == 2 for i in range(len(lengths))]}


def without_outcomes(data: gps.DemoDataset) -> gps.DemoDataset:
    return gps.DemoDataset(
        observations=data.observations, actions=data.actions, action_means=data.action_means,
        action_covariances=data.action_covariances, states=data.states,
        condition_ids=data.condition_ids, success=data.success, modes=data.modes,
        mode_names=data.mode_names, crash_reasons=data.crash_reasons, metadata=data.metadata)


def assert_same(a: gps.DemoDataset, b: gps.DemoDataset) -> None:
    assert len(a) == len(b)
    for name in ("observations", "actions", "action_means", "action_covariances", "states"):
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.condition_ids, b.condition_ids)
    np.testing.assert_array_equal(a.success, b.success)
    np.testing.assert_array_equal(a.modes, b.modes)
    assert a.modes.dtype == b.modes.dtype == np.int64
    assert a.mode_names == b.mode_names and a.mode_labels == b.mode_labels
    assert a.crash_reasons == b.crash_reasons
    assert a.metadata == b.metadata
    assert a.has_outcomes == b.has_outcomes
    if a.has_outcomes:
        for x, y in zip(a.rewards, b.rewards, strict=True):
            np.testing.assert_array_equal(x, y)
        for name in ("final_observations", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_contents_and_shapes():
    data = make_dataset()
    assert len(data) == 3 and data.num_transitions == 15
    assert (data.obs_dim, data.action_dim, data.state_dim) == (4, 2, 3)
    np.testing.assert_array_equal(data.lengths, [5, 3, 7])
    assert data.states[1].shape == (4, 3)
    assert data.metadata["seed"] == 3 and data.metadata["cost_weights"] == [1.0, 0.5]
    with pytest.raises(ValueError, match="read-only"):
        data.actions[0][0, 0] = 1.0


def test_modes_and_their_names():
    data = make_dataset(lengths=(2, 3, 4, 5))
    np.testing.assert_array_equal(data.modes, [0, 1, -1, 2])
    assert data.modes.dtype == np.int64 and data.modes.shape == (4,)
    assert data.mode_names == MODE_NAMES
    assert data.mode_labels == ("over", "under", None, "around")
    with pytest.raises(ValueError, match="read-only"):
        data.modes[0] = 1
    bare = gps.DemoDataset(observations=data.observations, actions=data.actions,
                           action_means=data.action_means,
                           action_covariances=data.action_covariances, states=data.states,
                           condition_ids=data.condition_ids, success=data.success)
    np.testing.assert_array_equal(bare.modes, [-1] * 4)
    assert bare.mode_names == () and bare.mode_labels == (None,) * 4
    as_array = gps.DemoDataset(**{**fields_of(data), "modes": np.array([2, 2, 0, -1]),
                                  "mode_names": list(MODE_NAMES)})
    assert as_array.mode_labels == ("around", "around", "over", None)
    assert as_array.mode_names == MODE_NAMES  # a tuple, whatever sequence was given


def fields_of(data: gps.DemoDataset) -> dict:
    """The constructor arguments of ``data``, without its modes, outcomes and metadata."""
    return {"observations": list(data.observations), "actions": list(data.actions),
            "action_means": list(data.action_means),
            "action_covariances": list(data.action_covariances), "states": list(data.states),
            "condition_ids": data.condition_ids, "success": data.success}


@pytest.mark.parametrize(("modes", "mode_names", "match"), [
    ([0, 3, -1], MODE_NAMES, r"modes\[1\] must be an integer from -1 \(no mode\) to 2 "
                              r"\(len\(mode_names\) - 1\), got 3"),
    ([0, 1, -2], MODE_NAMES, r"modes\[2\] .* got -2"),
    ([0, 0.5, 1], MODE_NAMES, r"modes\[1\] .* got 0.5"),
    ([0, 1, 1.0], MODE_NAMES, r"modes\[2\] .* got 1.0"),
    ([True, 0, 0], MODE_NAMES, r"modes\[0\] .* got True"),
    (["over", 0, 0], MODE_NAMES, r"modes\[0\] .* got 'over'"),
    ([None, 0, 0], MODE_NAMES, r"modes\[0\] .* got None"),
    ([-1, 0, -1], (), r"modes\[1\] must be an integer from -1 \(no mode\) to -1"),
    ([0, 1], MODE_NAMES, "modes has 2 entries but observations has 3"),
    ([0, 0, 0], "over", "mode_names must be a sequence of strings, got 'over'"),
    ([0, 0, 0], ("over", ""), r"mode_names\[1\] must be a non-empty string"),
    ([0, 0, 0], ("over", 2), r"mode_names\[1\] must be a non-empty string, got 2"),
    ([0, 0, 0], ("over", "under", "over"), r"mode_names must be distinct, got \['over'\]"),
])
def test_invalid_modes_and_mode_names_are_refused(modes, mode_names, match):
    with pytest.raises(ValueError, match=match):
        gps.DemoDataset(**fields_of(make_dataset()), modes=modes, mode_names=mode_names)


def test_outcomes():
    data = make_dataset()
    assert data.has_outcomes
    assert [r.shape for r in data.rewards] == [(5,), (3,), (7,)]
    assert data.final_observations.shape == (3, 4)
    np.testing.assert_array_equal(data.terminated, [True, True, False])
    np.testing.assert_array_equal(data.truncated, [False, False, True])
    for array in (data.rewards[0], data.final_observations, data.terminated, data.truncated):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0
    bare = without_outcomes(data)
    assert not bare.has_outcomes
    assert bare.rewards is bare.final_observations is bare.terminated is bare.truncated is None


def test_outcomes_do_not_change_the_transitions():
    with_them = make_dataset().transitions()
    without = without_outcomes(make_dataset()).transitions()
    assert with_them.keys() == without.keys()
    for name in with_them:
        np.testing.assert_array_equal(with_them[name], without[name], err_msg=name)


def test_transitions_are_flat_and_carry_precisions():
    data = make_dataset()
    flat = data.transitions()
    assert flat["observations"].shape == (15, 4) and flat["action_precisions"].shape == (15, 2, 2)
    np.testing.assert_array_equal(flat["trajectory_index"], [0] * 5 + [1] * 3 + [2] * 7)
    np.testing.assert_array_equal(flat["time_index"][5:8], [0, 1, 2])
    np.testing.assert_array_equal(flat["actions"][6], data.actions[1][1])
    np.testing.assert_array_equal(flat["states"][8], data.states[2][0])
    np.testing.assert_allclose(flat["action_precisions"] @ flat["action_covariances"],
                               np.broadcast_to(np.eye(2), (15, 2, 2)), atol=1e-12)


@pytest.mark.parametrize("outcomes", [True, False])
def test_save_load_round_trip_is_exact(tmp_path, outcomes):
    data = make_dataset(outcomes=outcomes)
    path = tmp_path / "demos.npz"
    data.save(path)
    assert_same(gps.DemoDataset.load(path), data)
    assert os.listdir(tmp_path) == ["demos.npz"]  # no temporary file left behind
    with np.load(path) as archive:
        header = json.loads(str(archive["header"][()]))
        assert header["version"] == FORMAT_VERSION == 3
        assert header["modes"] == [0, 1, -1] and header["mode_names"] == list(MODE_NAMES)
        assert "sides" not in header
        assert ("rewards" in archive.files) == outcomes


def test_save_creates_missing_folders(tmp_path):
    # The README's demos.save("demos/demos.npz") in a fresh folder raised FileNotFoundError.
    data = make_dataset()
    path = tmp_path / "demos" / "set" / "demos.npz"
    data.save(path)
    assert_same(gps.DemoDataset.load(path), data)


def write_old_format(path, data: gps.DemoDataset, version: int, sides) -> None:
    """Write ``data`` by hand as format version 1 or 2 wrote it.

    The header holds ``sides`` (N ``"left"``, ``"right"`` or None) in place of ``modes`` and
    ``mode_names``; version 1 has no outcome members, version 2 has them when ``data`` does.
    """
    header = {"format": FORMAT_NAME, "version": version, "num_trajectories": len(data),
              "sides": list(sides), "crash_reasons": list(data.crash_reasons),
              "metadata": data.metadata}
    members = {"header": np.array(json.dumps(header)), "lengths": data.lengths,
               "condition_ids": data.condition_ids, "success": data.success,
               **{name: np.concatenate(getattr(data, name)) for name in (
                   "observations", "actions", "action_means", "action_covariances", "states")}}
    if version == 2 and data.has_outcomes:
        members.update(rewards=np.concatenate(data.rewards),
                       final_observations=data.final_observations, terminated=data.terminated,
                       truncated=data.truncated)
    np.savez_compressed(path, **members)


def with_modes(data: gps.DemoDataset, modes, mode_names) -> gps.DemoDataset:
    """``data`` with other modes and mode names."""
    outcomes = ({name: getattr(data, name) for name in gps.dataset.OUTCOMES}
                if data.has_outcomes else {})
    return gps.DemoDataset(**fields_of(data), modes=modes, mode_names=mode_names,
                           crash_reasons=data.crash_reasons, metadata=data.metadata, **outcomes)


def test_a_version_2_file_loads_its_sides_as_modes_and_is_saved_as_version_3(tmp_path):
    data = make_dataset(lengths=(5, 3, 7, 2))
    path = tmp_path / "demos.npz"
    write_old_format(path, data, 2, ["left", None, "right", "left"])
    loaded = gps.DemoDataset.load(path)
    np.testing.assert_array_equal(loaded.modes, [0, -1, 1, 0])
    assert loaded.mode_names == gps.dataset.LEGACY_MODE_NAMES == ("left", "right")
    assert loaded.mode_labels == ("left", None, "right", "left") and loaded.has_outcomes
    assert_same(loaded, with_modes(data, [0, -1, 1, 0], ("left", "right")))
    loaded.save(path)
    with np.load(path) as archive:
        header = json.loads(str(archive["header"][()]))
    assert header["version"] == 3 and header["modes"] == [0, -1, 1, 0]
    assert header["mode_names"] == ["left", "right"] and "sides" not in header
    assert_same(gps.DemoDataset.load(path), loaded)


def test_the_header_keys_are_checked_per_version(tmp_path):
    data = make_dataset()
    path = tmp_path / "demos.npz"
    write_old_format(path, data, 2, ["left", "up", None])
    with pytest.raises(gps.DatasetFormatError,
                       match=r"v2 schema: sides\[1\] must be 'left', 'right' or null, got 'up'"):
        gps.DemoDataset.load(path)
    write_old_format(path, data, 2, ["left"])
    with pytest.raises(gps.DatasetFormatError, match="header sides must be a list of 3"):
        gps.DemoDataset.load(path)
    write_old_format(path, data, 2, ["left", "right", None])
    rewrite(path, {"modes": [0, 1, -1], "mode_names": ["left", "right"]})  # v3's keys in v2
    with pytest.raises(gps.DatasetFormatError, match=r"v2 schema: header keys"):
        gps.DemoDataset.load(path)
    data.save(path)
    rewrite(path, {"sides": ["left", "right", None]})  # v2's key in v3
    with pytest.raises(gps.DatasetFormatError, match=r"v3 schema: header keys"):
        gps.DemoDataset.load(path)
    data.save(path)
    rewrite(path, {"version": 2})  # modes and mode_names are not version 2's
    with pytest.raises(gps.DatasetFormatError, match=r"v2 schema: header keys"):
        gps.DemoDataset.load(path)


def test_a_version_1_file_loads_without_outcomes_and_is_saved_as_version_3(tmp_path):
    # A version-1 file is a version-2 file without the outcome members, with version 1.
    path = tmp_path / "demos.npz"
    data = make_dataset()
    write_old_format(path, data, 1, ["left", "right", None])
    loaded = gps.DemoDataset.load(path)
    assert_same(loaded, without_outcomes(with_modes(data, [0, 1, -1], ("left", "right"))))
    loaded.save(path)
    assert_same(gps.DemoDataset.load(path), loaded)
    write_old_format(path, data, 2, ["left", "right", None])
    rewrite(path, {"version": 1})  # outcome members are not version 1's
    with pytest.raises(gps.DatasetFormatError, match=r"v1 schema.*members"):
        gps.DemoDataset.load(path)


def test_save_overwrites_atomically_and_an_interrupted_save_leaves_the_old_file(
        tmp_path, monkeypatch):
    path = tmp_path / "demos.npz"
    old = make_dataset(lengths=(2,))
    old.save(path)

    def crash(file, **members):
        file.write(b"PK partial bytes")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", crash)
    with pytest.raises(KeyboardInterrupt):
        make_dataset().save(path)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == ["demos.npz"]
    assert_same(gps.DemoDataset.load(path), old)
    make_dataset().save(path)
    assert len(gps.DemoDataset.load(path)) == 3


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no dataset file"):
        gps.DemoDataset.load(tmp_path / "absent.npz")


def test_truncated_file(tmp_path):
    path = tmp_path / "demos.npz"
    make_dataset().save(path)
    content = path.read_bytes()
    for size in (0, 10, len(content) // 2, len(content) - 5):
        path.write_bytes(content[:size])
        with pytest.raises(gps.DatasetFormatError, match="truncated, corrupt"):
            gps.DemoDataset.load(path)


def test_corrupt_member_is_detected(tmp_path):
    path = tmp_path / "demos.npz"
    make_dataset().save(path)
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("observations.npy")
    content = bytearray(path.read_bytes())
    middle = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    content[middle] ^= 0xFF
    path.write_bytes(bytes(content))
    with pytest.raises(gps.DatasetFormatError):
        gps.DemoDataset.load(path)


def flip_positions(content: bytes, sample: int, seed: int) -> list[int]:
    """Bit positions to flip: a seeded sample over the file, plus every bit of the version,
    flag and compression fields of the first member's local header and central-directory
    entry (where a flip makes zipfile raise RuntimeError "is encrypted" or
    NotImplementedError "compression method is not supported").
    """
    (central,) = struct.unpack("<I", content[-6:-2])  # end record, no comment: the last 22 bytes
    assert content[:4] == b"PK\x03\x04" and content[central:central + 4] == b"PK\x01\x02"
    fields = [*range(4, 10), *range(central + 4, central + 12)]
    header_bits = [8 * byte + bit for byte in fields for bit in range(8)]
    rng = np.random.default_rng(seed)
    return sorted({*header_bits, *rng.choice(8 * len(content), size=sample, replace=False)})


def test_a_single_flipped_bit_loads_identically_or_raises_dataset_format_error(tmp_path):
    data = make_dataset(lengths=(2, 3))
    path = tmp_path / "demos.npz"
    data.save(path)
    content = path.read_bytes()
    outcomes = {"identical": 0, "DatasetFormatError": 0}
    for position in flip_positions(content, sample=300, seed=0):
        flipped = bytearray(content)
        flipped[position // 8] ^= 1 << (position % 8)
        path.write_bytes(bytes(flipped))
        try:
            loaded = gps.DemoDataset.load(path)
        except gps.DatasetFormatError:
            outcomes["DatasetFormatError"] += 1
        except Exception as error:
            pytest.fail(f"bit {position}: {type(error).__name__}: {error} escaped load")
        else:
            # The zip's CRC-32 guards every member, so a flip in stored data never loads.
            assert_same(loaded, data)
            outcomes["identical"] += 1
    assert outcomes["identical"] > 0 and outcomes["DatasetFormatError"] > 0, outcomes


def reads_unreadable_files(folder: pathlib.Path) -> bool:
    """Whether this process can read a file of mode 0o000 (root can: chmod does not stop it)."""
    probe = folder / "probe"
    probe.write_bytes(b"")
    probe.chmod(0o000)
    try:
        probe.read_bytes()
        return True
    except PermissionError:
        return False
    finally:
        probe.unlink()


def test_an_unreadable_file_is_a_permission_error_naming_it(tmp_path):
    if reads_unreadable_files(tmp_path):
        pytest.skip("this process reads files without read permission (root)")
    path = tmp_path / "demos.npz"
    make_dataset().save(path)
    path.chmod(0o000)
    try:
        with pytest.raises(PermissionError, match=r"demos\.npz") as raised:
            gps.DemoDataset.load(path)
        assert not isinstance(raised.value, gps.DatasetFormatError)
    finally:
        path.chmod(0o644)


def test_a_folder_in_place_of_the_file_is_an_os_error_not_corruption(tmp_path):
    (tmp_path / "demos.npz").mkdir()
    # IsADirectoryError; PermissionError on Windows. Before: "no dataset file" (FileNotFoundError).
    with pytest.raises((IsADirectoryError, PermissionError), match=r"demos\.npz"):
        gps.DemoDataset.load(tmp_path / "demos.npz")


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_saved_files_honour_the_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        make_dataset().save(tmp_path / "demos.npz")
    finally:
        os.umask(previous)
    assert (tmp_path / "demos.npz").stat().st_mode & 0o777 == 0o666 & ~umask


# Saves argv[1] and is killed (os._exit: no except or finally runs) halfway through the write.
KILLED_SAVE = """
import os, sys
import numpy as np
from tests.gps.test_dataset import make_dataset

def die(file, **members):
    file.write(b"PK partial bytes")
    file.flush()
    os._exit(9)

np.savez_compressed = die
make_dataset().save(sys.argv[1])
"""


def test_the_next_save_removes_what_a_killed_save_left(tmp_path):
    path = tmp_path / "demos.npz"
    root = pathlib.Path(__file__).resolve().parents[2]
    killed = subprocess.run([sys.executable, "-c", KILLED_SAVE, str(path)], cwd=root)
    assert killed.returncode == 9
    (leftover,) = os.listdir(tmp_path)
    assert leftover.startswith(".demos.npz.") and leftover.endswith(".tmp")
    legacy = ".demos.npz.k3_x9qaz.tmp"  # a leftover of the tempfile names used before
    others = [".demos.npz.x.abcd1234.tmp", ".other.npz.abcd1234.tmp"]  # of other files
    for name in [legacy, *others]:
        (tmp_path / name).write_bytes(b"partial")
    make_dataset().save(path)
    assert sorted(os.listdir(tmp_path)) == sorted(["demos.npz", *others])
    assert len(gps.DemoDataset.load(path)) == 3


def rewrite(path, header_update=None, drop=(), replace=None):
    """Rewrite a saved dataset with a modified header and members."""
    with np.load(path, allow_pickle=False) as archive:
        members = {name: archive[name] for name in archive.files if name not in drop}
    header = json.loads(str(members["header"][()]))
    header.update(header_update or {})
    members["header"] = np.array(json.dumps(header))
    members.update(replace or {})
    np.savez(path, **members)


def test_wrong_version(tmp_path):
    path = tmp_path / "demos.npz"
    make_dataset().save(path)
    rewrite(path, {"version": FORMAT_VERSION + 1})
    with pytest.raises(gps.DatasetFormatError,
                       match="version 4; this code reads versions 1, 2, 3"):
        gps.DemoDataset.load(path)
    rewrite(path, {"version": True})
    with pytest.raises(gps.DatasetFormatError, match="version True"):
        gps.DemoDataset.load(path)


def test_other_npz_files_are_not_datasets(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, weights=np.ones(3))
    with pytest.raises(gps.DatasetFormatError, match="no header"):
        gps.DemoDataset.load(path)
    np.save(tmp_path / "array.npy", np.ones(3))
    with pytest.raises(gps.DatasetFormatError, match=r"single \.npy array"):
        gps.DemoDataset.load(tmp_path / "array.npy")
    rewrite_path = tmp_path / "demos.npz"
    make_dataset().save(rewrite_path)
    rewrite(rewrite_path, {"format": "something.else"})
    with pytest.raises(gps.DatasetFormatError, match=r"not a snnpc\.DemoDataset file"):
        gps.DemoDataset.load(rewrite_path)


@pytest.mark.parametrize(("header_update", "drop", "replace", "match"), [
    (None, ("states",), None, "members"),
    ({"extra": 1}, (), None, "header keys"),
    ({"num_trajectories": 4}, (), None, "lengths must be 4"),
    ({"modes": [0]}, (), None, "modes must be a list of 3"),
    ({"modes": "0 1 -1"}, (), None, "modes must be a list of 3"),
    ({"mode_names": "over under around"}, (), None, "mode_names must be a list of strings"),
    ({"mode_names": ["over"]}, (), None, r"modes\[1\] must be an integer from -1 \(no mode\) "
                                         r"to 0"),
    ({"mode_names": ["over", "over", "around"]}, (), None, "mode_names must be distinct"),
    (None, (), {"lengths": np.array([5, 3, 6])}, "observations must be float64 with 14 rows"),
    (None, (), {"states": np.zeros((17, 3))}, "states must have 18 rows"),
    (None, (), {"success": np.array([1, 0, 1])}, "success must be a sequence of booleans"),
    (None, (), {"action_covariances": np.zeros((15, 2, 2))}, "positive definite"),
    ({"modes": [0, 1, 1.5]}, (), None, r"modes\[2\] .* got 1.5"),
    ({"modes": [0, True, -1]}, (), None, r"modes\[1\] .* got True"),
    (None, ("truncated",), None, r"v3 schema.*members"),
    (None, (), {"rewards": np.zeros(14)}, "rewards must be float64 with 15 rows"),
    (None, (), {"final_observations": np.zeros((2, 4))},
     "final_observations must be float64 with 3 rows"),
    (None, (), {"final_observations": np.zeros((3, 5))}, r"final_observations\[0\] must have"),
    (None, (), {"terminated": np.array([1, 1, 0])}, "terminated must be a sequence of booleans"),
    (None, (), {"truncated": np.zeros(2, dtype=bool)}, "truncated has 2 entries"),
    (None, (), {"rewards": np.full(15, np.inf)}, r"rewards\[0\] contains NaN or infinite"),
])
def test_wrong_schema(tmp_path, header_update, drop, replace, match):
    path = tmp_path / "demos.npz"
    make_dataset().save(path)
    rewrite(path, header_update, drop, replace)
    with pytest.raises(gps.DatasetFormatError, match=match):
        gps.DemoDataset.load(path)


def test_split_subset_and_concatenate():
    data = make_dataset(lengths=(2, 3, 4, 5, 6))
    train, test = data.split(0.6, seed=1)
    assert (len(train), len(test)) == (3, 2)
    assert sorted([*train.condition_ids, *test.condition_ids]) == [0, 1, 2, 3, 4]
    again, _ = data.split(0.6, seed=1)
    np.testing.assert_array_equal(again.condition_ids, train.condition_ids)
    assert train.metadata == data.metadata
    picked = data.subset([4, 0])
    np.testing.assert_array_equal(picked.condition_ids, [4, 0])
    np.testing.assert_array_equal(picked.observations[0], data.observations[4])
    assert_same(gps.DemoDataset.concatenate([data.subset([0, 1]), data.subset([2, 3, 4])]), data)
    other = make_dataset(lengths=(2,))
    merged = gps.DemoDataset.concatenate([data, gps.DemoDataset.concatenate(
        [other], metadata={"env_id": "other"})])
    assert merged.metadata["parts"][1] == {"env_id": "other"} and len(merged) == 6
    with pytest.raises(ValueError, match="leaves one part empty"):
        data.split(0.05)
    with pytest.raises(ValueError, match="indices"):
        data.subset([5])
    with pytest.raises(ValueError, match="disagree"):
        gps.DemoDataset.concatenate([data, make_dataset(obs_dim=5)])


def test_subset_and_concatenate_keep_the_modes():
    data = make_dataset(lengths=(2, 3, 4, 5, 6))  # modes 0, 1, -1, 2, 0
    picked = data.subset([3, 2, 0])
    np.testing.assert_array_equal(picked.modes, [2, -1, 0])
    assert picked.mode_names == MODE_NAMES and picked.mode_labels == ("around", None, "over")
    train, test = data.split(0.6, seed=1)
    assert sorted([*train.modes, *test.modes]) == sorted(data.modes)
    merged = gps.DemoDataset.concatenate([data.subset([4, 1]), data.subset([3])])
    np.testing.assert_array_equal(merged.modes, [0, 1, 2])
    assert merged.mode_names == MODE_NAMES
    unnamed = with_modes(data, None, ())
    other = with_modes(data, [1, 0, 0, 1, -1], ("left", "right"))
    for parts, first, second in (([data, other], MODE_NAMES, ("left", "right")),
                                 ([data, data, unnamed], MODE_NAMES, ())):
        message = (rf"datasets disagree on mode_names: datasets\[0\] has "
                   rf"{re.escape(repr(first))}, datasets\[{len(parts) - 1}\] has "
                   rf"{re.escape(repr(second))}")
        with pytest.raises(ValueError, match=message):
            gps.DemoDataset.concatenate(parts)


def test_subset_and_concatenate_carry_the_outcomes():
    data = make_dataset(lengths=(2, 3, 4, 5, 6))
    picked = data.subset([4, 0])
    np.testing.assert_array_equal(picked.rewards[0], data.rewards[4])
    np.testing.assert_array_equal(picked.final_observations, data.final_observations[[4, 0]])
    np.testing.assert_array_equal(picked.terminated, data.terminated[[4, 0]])
    np.testing.assert_array_equal(picked.truncated, data.truncated[[4, 0]])
    assert_same(gps.DemoDataset.concatenate([data.subset([0, 1]), data.subset([2, 3, 4])]), data)
    mixed = gps.DemoDataset.concatenate([data.subset([0]), without_outcomes(data.subset([1]))])
    assert len(mixed) == 2 and not mixed.has_outcomes


def test_construction_rejects_bad_trajectories():
    data = make_dataset()
    fields = {"observations": list(data.observations), "actions": list(data.actions),
              "action_means": list(data.action_means),
              "action_covariances": list(data.action_covariances),
              "states": list(data.states), "condition_ids": [0, 1, 2],
              "success": [True, False, True]}
    outcomes = {"rewards": list(data.rewards), "final_observations": data.final_observations,
                "terminated": data.terminated, "truncated": data.truncated}
    cases = [
        ({"states": [s[:-1] for s in data.states]}, r"states\[0\] \(T_i \+ 1 rows\)"),
        ({"actions": [*data.actions[:2], np.zeros((7, 3))]}, r"actions\[2\] must have shape"),
        ({"observations": [*data.observations[:2], np.zeros((7, 5))]}, "obs_dim 5"),
        ({"action_means": [*data.action_means[:2], np.full((7, 2), np.nan)]}, "NaN"),
        ({"condition_ids": [0, 1]}, "condition_ids has 2 entries"),
        ({"condition_ids": [0.5, 1, 2]}, "condition_ids must be a sequence of integers"),
        ({"observations": []}, "at least one trajectory"),
        ({"crash_reasons": [None, 3, None]}, r"crash_reasons\[1\]"),
        ({"metadata": {"f": object()}}, "JSON-serializable"),
        ({"rewards": [np.zeros(5), np.zeros(3), np.zeros(7)]},
         "come together: give all or none, got only rewards"),
        ({**outcomes, "rewards": [np.zeros(5), np.zeros((3, 1)), np.zeros(7)]},
         r"rewards\[1\] must have shape \(3\)"),
        ({**outcomes, "rewards": [np.zeros(5), np.zeros(3), np.full(7, np.nan)]},
         r"rewards\[2\] contains NaN"),
        ({**outcomes, "final_observations": np.zeros((3, 5))},
         r"final_observations\[0\] must have shape \(4\)"),
        ({**outcomes, "final_observations": np.zeros((2, 4))}, "final_observations has 2"),
        ({**outcomes, "terminated": [1, 0, 1]}, "terminated must be a sequence of booleans"),
        ({**outcomes, "truncated": [False]}, "truncated has 1 entries"),
    ]
    for change, match in cases:
        with pytest.raises(ValueError, match=match):
            gps.DemoDataset(**{**fields, **change})
