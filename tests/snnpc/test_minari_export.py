"""`snnpc export minari`: real demonstrations written as a Minari dataset, then loaded, sampled,
their env recovered and their actions replayed in it in a fresh process; existing ids kept
unless forced; old-format files and datasets without a matching env refused.

Every test writes its Minari datasets under its own ``tmp_path`` (``MINARI_DATASETS_PATH``).
"""

import json
import os
import subprocess
import sys

import minari
import numpy as np
import pytest

import gps
from snnpc.cli import main
from snnpc.minari_export import MinariExportError, export_minari, minari_dataset_path
from snnpc.runfolder import write_artifact
from snnpc.tasks import quadrotor
from tests.gps.test_dataset import write_old_format

# Minari's nagging about the optional author, author_email and code_permalink left out here.
pytestmark = pytest.mark.filterwarnings("ignore:`(author|author_email|code_permalink)` is set "
                                        "to None:UserWarning")

DATASET_ID = "snnpc/quadrotor-ilqg-v0"
ENV_KWARGS = {"obs_mode": "laser"}  # not the env's default: the export must carry it

# Loads the Minari dataset argv[1], samples all its episodes, recovers its env and replays each
# episode's actions from the recorded initial state; saves everything to the .npz argv[2].
READER = """
import json, sys
import minari
import numpy as np

dataset = minari.load_dataset(sys.argv[1])
episodes = sorted(dataset.sample_episodes(dataset.total_episodes), key=lambda e: e.id)
metadata = list(dataset.storage.get_episode_metadata([e.id for e in episodes]))
env, eval_env = dataset.recover_environment(), dataset.recover_environment(eval_env=True)
arrays = {}
for episode, episode_metadata in zip(episodes, metadata, strict=True):
    initial_state = episode_metadata["options"]["initial_state"]
    observation, _ = env.reset(options={"initial_state": initial_state})
    observations, rewards = [observation], []
    for action in episode.actions:
        observation, reward, terminated, truncated, _ = env.step(action)
        observations.append(observation)
        rewards.append(reward)
    key = str(episode.id)
    arrays.update({
        f"{key}/observations": episode.observations, f"{key}/actions": episode.actions,
        f"{key}/rewards": episode.rewards, f"{key}/terminations": episode.terminations,
        f"{key}/truncations": episode.truncations, f"{key}/initial_state": initial_state,
        **{f"{key}/infos/{name}": value for name, value in episode.infos.items()},
        f"{key}/replay/observations": np.array(observations),
        f"{key}/replay/rewards": np.array(rewards),
        f"{key}/replay/flags": np.array([terminated, truncated])})
np.savez(sys.argv[2], **arrays)
print(json.dumps({
    "episodes": [int(e.id) for e in episodes], "total_steps": int(dataset.total_steps),
    "env": [env.spec.id, env.spec.kwargs], "eval_env": [eval_env.spec.id, eval_env.spec.kwargs],
    "action_dtype": str(dataset.action_space.dtype),
    "demonstrations": dataset.storage.metadata["snnpc_demonstrations"]["seed"]}))
"""


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    """Minari's datasets folder for the test, never ~/.minari."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture(scope="module")
def demos():
    """Two real rollouts (one per condition, one each side), laser observations (about 1 s)."""
    return quadrotor.collect_demonstrations(n_conditions=2, n_rollouts=1, seed=7, progress=False,
                                            sides=["left", "right"], **ENV_KWARGS)


@pytest.fixture
def demos_file(demos, tmp_path):
    path = tmp_path / "demos.npz"
    demos.save(path)
    return path


def with_metadata(data: gps.DemoDataset, **changes) -> gps.DemoDataset:
    """``data`` with some metadata entries changed (None: removed)."""
    metadata = {**data.metadata, **changes}
    return gps.DemoDataset(
        observations=data.observations, actions=data.actions, action_means=data.action_means,
        action_covariances=data.action_covariances, states=data.states,
        condition_ids=data.condition_ids, success=data.success, modes=data.modes,
        mode_names=data.mode_names, crash_reasons=data.crash_reasons, rewards=data.rewards,
        final_observations=data.final_observations, terminated=data.terminated,
        truncated=data.truncated,
        metadata={key: value for key, value in metadata.items() if value is not None})


def test_an_exported_dataset_loads_samples_recovers_its_env_and_replays_in_a_fresh_process(
        demos, demos_file, minari_root, tmp_path, capsys):
    assert main(["export", "minari", DATASET_ID, "--demos", str(demos_file),
                 "--author", "snnpc tests"]) == 0
    assert f"wrote Minari dataset {DATASET_ID} (2 episodes" in capsys.readouterr().out
    assert minari_dataset_path(DATASET_ID) == minari_root / DATASET_ID
    out = tmp_path / "episodes.npz"
    read = subprocess.run([sys.executable, "-c", READER, DATASET_ID, str(out)],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MINARI_DATASETS_PATH": str(minari_root)})
    assert read.returncode == 0, read.stderr
    summary = json.loads(read.stdout.splitlines()[-1])
    assert summary["episodes"] == [0, 1] and summary["total_steps"] == demos.num_transitions
    assert summary["env"] == summary["eval_env"] == ["QuadrotorObstacle-v0", ENV_KWARGS]
    assert summary["action_dtype"] == "float64" and summary["demonstrations"] == 7

    with np.load(out) as episodes:
        for i in range(len(demos)):
            steps = demos.lengths[i]

            def get(name, i=i):
                return episodes[f"{i}/{name}"]

            observations = get("observations")
            assert observations.shape == (steps + 1, 40) and observations.dtype == np.float32
            np.testing.assert_array_equal(observations[:-1], demos.observations[i])
            np.testing.assert_array_equal(observations[-1], demos.final_observations[i])
            np.testing.assert_array_equal(get("actions"), demos.actions[i])
            np.testing.assert_array_equal(get("rewards"), demos.rewards[i])
            assert get("rewards").sum() == demos.rewards[i].sum()
            last = np.arange(steps) == steps - 1
            np.testing.assert_array_equal(get("terminations"), last & demos.terminated[i])
            np.testing.assert_array_equal(get("truncations"), last & demos.truncated[i])
            np.testing.assert_array_equal(get("initial_state"), demos.states[i][0])
            np.testing.assert_array_equal(get("infos/state"), demos.states[i])
            for name, recorded in (("action_mean", demos.action_means[i]),
                                   ("action_covariance", demos.action_covariances[i])):
                info = get(f"infos/{name}")
                assert info.shape == (steps + 1, *recorded.shape[1:])
                np.testing.assert_array_equal(info[:-1], recorded)
                assert np.isnan(info[-1]).all()  # no action after the final observation
            # The recovered env, fed the dataset's actions, gives the dataset's rewards,
            # observations and end flags exactly.
            np.testing.assert_array_equal(get("replay/rewards"), get("rewards"))
            np.testing.assert_array_equal(get("replay/observations"), observations)
            np.testing.assert_array_equal(get("replay/flags"),
                                          [demos.terminated[i], demos.truncated[i]])


def test_an_existing_dataset_is_kept_unless_forced(demos, demos_file, capsys):
    export_minari(demos.subset([0]), DATASET_ID)
    arguments = ["export", "minari", DATASET_ID, "--demos", str(demos_file)]
    assert main(arguments) == 1
    assert "--force" in capsys.readouterr().err
    with pytest.raises(FileExistsError, match="exists"):
        export_minari(demos, DATASET_ID)
    assert minari.load_dataset(DATASET_ID).total_episodes == 1
    assert main([*arguments, "--force"]) == 0
    replaced = minari.load_dataset(DATASET_ID)
    assert replaced.total_episodes == 2 and replaced.total_steps == demos.num_transitions


def test_a_failed_forced_export_keeps_the_old_dataset(demos):
    export_minari(demos, DATASET_ID)
    with pytest.raises(MinariExportError):
        export_minari(with_metadata(demos, env_kwargs={}), DATASET_ID, force=True)
    assert minari.load_dataset(DATASET_ID).total_episodes == 2


def test_an_old_format_file_is_refused_with_what_to_do(demos, demos_file, capsys):
    # A version-1 file: no outcome members, header version 1 with sides.
    write_old_format(demos_file, demos, 1, demos.mode_labels)
    old = gps.DemoDataset.load(demos_file)
    assert not old.has_outcomes
    assert main(["export", "minari", DATASET_ID, "--demos", str(demos_file)]) == 2
    error = capsys.readouterr().err
    assert "format version 1" in error and "recollect" in error and len(error.splitlines()) == 1
    assert not minari_dataset_path(DATASET_ID).exists()


@pytest.mark.parametrize(("changes", "match"), [
    ({"env_id": None}, "must name its env"),
    ({"env_kwargs": "laser"}, "must name its env"),
    ({"env_kwargs": {"obs_mode": "sonar"}}, "cannot make the dataset's env"),
    ({"env_kwargs": {}}, r"observation space Box\(50,\), but the dataset's observations have 40"),
    ({"env_kwargs": {**ENV_KWARGS, "n_beams": 20}}, r"Box\(20,\), but"),
    ({"env_id": "CartPole-v1", "env_kwargs": {}}, "observation space"),
])
def test_a_dataset_without_its_env_is_refused(demos, changes, match):
    with pytest.raises(MinariExportError, match=match):
        export_minari(with_metadata(demos, **changes), DATASET_ID)
    assert not minari_dataset_path(DATASET_ID).exists()


@pytest.mark.parametrize("dataset_id", ["no-version", "../escape-v0", "/absolute-v0"])
def test_a_malformed_dataset_id_is_refused(demos, demos_file, dataset_id, capsys):
    with pytest.raises(ValueError, match=r"\(namespace/\)name-vN"):
        export_minari(demos, dataset_id)
    assert main(["export", "minari", dataset_id, "--demos", str(demos_file)]) == 2
    assert "name-vN" in capsys.readouterr().err


def test_a_run_folder_is_read_through_its_checksums(demos, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    assert main(["export", "minari", DATASET_ID, "--run", str(run)]) == 2
    assert "has no demos.npz" in capsys.readouterr().err
    write_artifact(run, run / "demos.npz", demos.save)
    assert main(["export", "minari", DATASET_ID, "--run", str(run)]) == 0
    assert minari.load_dataset(DATASET_ID).total_episodes == 2
    with open(run / "demos.npz", "ab") as file:
        file.write(b"changed")
    assert main(["export", "minari", DATASET_ID, "--run", str(run), "--force"]) == 2
    assert "corrupt" in capsys.readouterr().err


def test_a_missing_or_corrupt_file_is_one_line(tmp_path, capsys):
    assert main(["export", "minari", DATASET_ID, "--demos", str(tmp_path / "absent.npz")]) == 2
    assert "no dataset file" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert main(["export", "minari", DATASET_ID, "--demos", str(tmp_path / "junk.npz")]) == 2
    error = capsys.readouterr().err
    assert "truncated, corrupt" in error and len(error.splitlines()) == 1


def test_without_minari_the_command_says_how_to_install_it(demos_file, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari raises ImportError
    monkeypatch.delitem(sys.modules, "snnpc.minari_export")
    assert main(["export", "minari", DATASET_ID, "--demos", str(demos_file)]) == 2
    assert "pip install 'snnpc[minari]'" in capsys.readouterr().err
