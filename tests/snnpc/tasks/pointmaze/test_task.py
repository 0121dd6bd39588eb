"""PointMaze's demonstrations and metrics, and `snnpc benchmark --tasks pointmaze --quick`."""

import json

import gymnasium as gym
import numpy as np
import pytest

from gps import DemoDataset
from snnpc.cli import main
from snnpc.imitation import METHODS
from snnpc.tasks.pointmaze.demonstrations import (
    DemoSettings,
    WaypointController,
    collect_demonstrations,
)
from snnpc.tasks.pointmaze.maze import ENV_ID, N_ROUTES, ROUTE_NAMES, ROUTES
from snnpc.tasks.pointmaze.metrics import evaluate_policy

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def demos():
    return collect_demonstrations(n_per_mode=3, seed=7)


def test_every_demonstration_reaches_the_goal_along_its_planned_route(demos):
    assert len(demos) == 3 * N_ROUTES
    assert demos.success.all()
    assert demos.mode_names == ROUTE_NAMES
    np.testing.assert_array_equal(demos.modes, demos.metadata["planned_routes"])
    assert np.bincount(demos.modes, minlength=N_ROUTES).tolist() == [3] * N_ROUTES
    for obs, actions, means in zip(demos.observations, demos.actions, demos.action_means,
                                   strict=True):
        assert obs.shape[1] == 6 and len(obs) < 300  # within the time limit
        assert np.abs(actions).max() <= 1.0 and np.abs(means).max() <= 1.0
    # the noise is D4RL's: N(0, 0.5^2) per axis, then clipped; its covariance recorded
    np.testing.assert_allclose(demos.action_covariances[0][0], 0.25 * np.eye(2))
    means = np.concatenate(demos.action_means)
    noise = np.concatenate(demos.actions) - means
    # What clip(m + e) - m with e ~ N(0, 0.5^2) gives at these means, by fresh draws: the
    # mean square of ~6,000 steps x 2 axes agrees within 5% (its relative standard error is
    # about 2%).
    draws = np.random.default_rng(0).normal(0.0, 0.5, (200, *means.shape))
    expected = ((np.clip(means + draws, -1.0, 1.0) - means) ** 2).mean()
    assert (noise**2).mean() == pytest.approx(expected, rel=0.05)


def test_demonstrations_are_seeded_and_survive_a_save(demos, tmp_path):
    again = collect_demonstrations(n_per_mode=3, seed=7)
    for a, b in zip(again.observations, demos.observations, strict=True):
        np.testing.assert_array_equal(a, b)
    path = tmp_path / "demos.npz"
    demos.save(path)
    loaded = DemoDataset.load(path)
    assert loaded.mode_labels == demos.mode_labels
    assert set(loaded.mode_labels) == set(ROUTE_NAMES)
    other = collect_demonstrations(n_per_mode=3, seed=8)
    assert not np.array_equal(other.observations[0], demos.observations[0])


def test_snnpc_benchmark_runs_every_method_on_pointmaze(tmp_path):
    """The quick grid on PointMaze alone: every method trains, flies and is scored."""
    out = tmp_path / "grid"
    assert main(["benchmark", "--tasks", "pointmaze", "--quick", "--seeds", "0",
                 "--no-progress", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    table = results["tasks"]["pointmaze"]
    assert table["env_id"] == ENV_ID and table["mode_names"] == list(ROUTE_NAMES)
    assert table["entropy_name"] == "route entropy"
    assert set(table["methods"]) == set(METHODS)
    run = out / "pointmaze" / "seed0"
    assert (run / "paths.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from snnpc.policy_files import load_policy

    for method, entry in table["methods"].items():
        record = entry["per_seed"][0]
        labels = np.array(record["outcomes"]["labels"])
        successes = np.array(record["outcomes"]["successes"])
        assert len(successes) == 24 and ((labels >= -1) & (labels < N_ROUTES)).all()
        assert (labels[~successes] == -1).all()
        # every saved model loads with its env record and flies PointMaze's spaces
        env = gym.make(ENV_ID)
        _, env_id, _ = load_policy(run / "models" / method / "seed0.zip", env=env)
        assert env_id == ENV_ID
        env.close()
    assert "## pointmaze (PointMazeRoutes-v0" in (out / "benchmark.md").read_text()


class RoutePolicy:
    """The demonstrator as an SB3-style predictor: route ``index`` in every episode, no noise."""

    def __init__(self, index):
        self.index = index
        self.controllers = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        if episode_start is not None and episode_start.all():
            self.controllers = [
                WaypointController(ROUTES[self.index], obs[0:2], np.random.default_rng(0),
                                   DemoSettings(action_std=0.0)) for obs in observation]
        return np.stack([c.act(obs)[1] for c, obs in zip(self.controllers, observation,
                                                         strict=True)]), None


def test_test_rollouts_are_labelled_by_the_route_flown_and_reused_envs_repeat_them():
    first = evaluate_policy(RoutePolicy(4), n_rollouts=6, seed=3, bootstrap=20)
    assert first.success_rate == 1.0
    assert first.modes.tolist() == [4] * 6 and first.entropy == 0.0
    again = evaluate_policy(RoutePolicy(4), n_rollouts=6, seed=3, bootstrap=20)
    for a, b in zip(first.paths, again.paths, strict=True):
        np.testing.assert_array_equal(a, b)
    other = evaluate_policy(RoutePolicy(1), n_rollouts=6, seed=3, bootstrap=20)
    assert other.modes.tolist() == [1] * 6
    assert other.summary()["crashes"] == 0
