"""Scripted Avoiding demonstrations: all 24 modes, equally often, all successful, seeded."""

import numpy as np
import pytest

from avoiding_gym import GOAL_Y, N_MODES, ROW_Y, START_POSITION, mode_gaps
from gps import DemoDataset
from snnpc.tasks.avoiding import (
    MODE_NAMES,
    DemoSettings,
    ScriptedPolicy,
    collect_demonstrations,
    gap_centres,
    reference_path,
)


@pytest.fixture(scope="module")
def dataset():
    return collect_demonstrations(n_per_mode=2, seed=0)


def test_gap_centres_by_hand():
    np.testing.assert_allclose(np.concatenate(gap_centres()),
                               [0.425, 0.575, 0.35, 0.5, 0.65, 0.275, 0.425, 0.575, 0.725])


def test_the_demonstrations_cover_all_24_modes_equally_and_all_succeed(dataset):
    metadata = dataset.metadata
    assert len(dataset) == 48
    assert dataset.modes.tolist() == metadata["planned_modes"]
    np.testing.assert_array_equal(np.bincount(dataset.modes, minlength=N_MODES),
                                  np.full(N_MODES, 2))
    assert dataset.success.all() and set(dataset.crash_reasons) == {None}
    assert dataset.terminated.all() and not dataset.truncated.any()
    assert dataset.mode_names == MODE_NAMES and len(MODE_NAMES) == N_MODES
    assert MODE_NAMES[15] == "gaps 1-0-3"  # 12 g_1 + 4 g_2 + g_3
    assert dataset.mode_labels == tuple("gaps {}-{}-{}".format(*mode_gaps(m))
                                        for m in metadata["planned_modes"])
    assert metadata["env_id"] == "Avoiding-v0" and metadata["env_kwargs"] == {}
    assert metadata["settings"]["action_std"] == DemoSettings().action_std
    np.testing.assert_array_equal(dataset.condition_ids, np.arange(48))


def test_the_fields_follow_the_env(dataset):
    assert (dataset.obs_dim, dataset.action_dim, dataset.state_dim) == (4, 2, 4)
    std = DemoSettings().action_std
    for i in range(len(dataset)):
        obs, states, actions = dataset.observations[i], dataset.states[i], dataset.actions[i]
        np.testing.assert_array_equal(obs, states[:-1].astype(np.float32))
        np.testing.assert_array_equal(dataset.final_observations[i],
                                      states[-1].astype(np.float32))
        np.testing.assert_array_equal(states[0], START_POSITION * 2)
        # d_{t+1} = d_t + a_t; p_{t+1} = p_t + 0.5 (d_{t+1} - p_t)
        np.testing.assert_allclose(states[1:, :2], states[:-1, :2] + actions, atol=1e-7)
        np.testing.assert_allclose(states[1:, 2:], states[:-1, 2:] + 0.5 * (
            states[1:, :2] - states[:-1, 2:]), atol=1e-12)
        assert np.abs(actions).max() <= 0.02 and np.abs(dataset.action_means[i]).max() <= 0.02
        np.testing.assert_array_equal(dataset.action_covariances[i],
                                      np.broadcast_to(std**2 * np.eye(2), (len(obs), 2, 2)))
        rewards = dataset.rewards[i]
        assert rewards[-1] == 1.0 and not rewards[:-1].any()
        assert states[-1, 3] > GOAL_Y >= states[-2, 3]


def test_seeded(dataset, tmp_path):
    again = collect_demonstrations(n_per_mode=2, seed=0)
    other = collect_demonstrations(n_per_mode=2, seed=1)
    for a, b in zip(dataset.actions, again.actions, strict=True):
        np.testing.assert_array_equal(a, b)
    assert dataset.metadata == again.metadata
    assert dataset.metadata["planned_modes"] != other.metadata["planned_modes"]
    dataset.save(tmp_path / "avoiding.npz")
    loaded = DemoDataset.load(tmp_path / "avoiding.npz")
    assert loaded.metadata == dataset.metadata and loaded.mode_labels == dataset.mode_labels
    np.testing.assert_array_equal(np.concatenate(loaded.states), np.concatenate(dataset.states))


def test_a_random_start_distribution_is_followed():
    noisy = collect_demonstrations(n_per_mode=1, seed=2, env_kwargs={"start_noise": 0.1})
    starts = np.array([x[0] for x in noisy.states])
    assert noisy.success.all() and noisy.metadata["env_kwargs"] == {"start_noise": 0.1}
    assert np.ptp(starts[:, 2:], axis=0).min() > 0.1


def test_a_noiseless_reference_path_passes_the_gap_centres():
    settings = DemoSettings(waypoint_std=0.0)
    path = reference_path(START_POSITION, 9, np.random.default_rng(0), settings)  # gaps 0, 2, 1
    np.testing.assert_allclose(path[0], START_POSITION)
    assert path[-1, 1] == pytest.approx(GOAL_Y + settings.end_margin)
    assert np.all(np.diff(path[:, 1]) > 0)
    assert np.abs(np.diff(path, axis=0)).sum(axis=1).max() <= 5e-4 + 1e-12
    for row_y, centre in zip(ROW_Y, [0.425, 0.65, 0.425], strict=True):
        near = np.abs(path[:, 1] - row_y) <= settings.band
        np.testing.assert_allclose(path[near, 0], centre)


def test_scripted_policy_predicts_like_sb3():
    policy = ScriptedPolicy(seed=0)
    obs = np.array(START_POSITION * 2, dtype=np.float32)
    action, state = policy.predict(obs, episode_start=np.array([True]))
    assert action.shape == (2,) and action.dtype == np.float32 and state is None
    actions, _ = policy.predict(np.stack([obs] * 3), episode_start=np.ones(3, dtype=bool),
                                deterministic=True)
    assert actions.shape == (3, 2) and np.abs(actions).max() <= 0.02


@pytest.mark.parametrize("kwargs", [{"steps": (0, 10)}, {"steps": (20, 10)}, {"gain": 0.0},
                                    {"band": 0.1}, {"action_std": 0.0},
                                    {"waypoint_std": -1.0}, {"end_margin": float("nan")}])
def test_settings_are_validated(kwargs):
    with pytest.raises(ValueError):
        DemoSettings(**kwargs)


@pytest.mark.parametrize("n", [0, 1.0, True])
def test_n_per_mode_is_validated(n):
    with pytest.raises(ValueError, match="n_per_mode"):
        collect_demonstrations(n_per_mode=n)
