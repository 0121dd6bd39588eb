"""The imitation benchmark's evaluation: the entropy's interval and lockstep rollouts."""

import math

import gymnasium as gym
import numpy as np
import pytest

from snnpc.imitation import EpisodeOutcome, ModeEvaluation, entropy_interval, evaluate_in_lockstep
from snnpc.tasks.base import normalized_entropy


def test_entropy_interval_is_the_basic_bootstrap():
    modes = np.random.default_rng(1).integers(0, 24, 200)
    successes = np.arange(200) % 5 != 0
    low, high = entropy_interval(modes, successes, 24, bootstrap=500, seed=3)
    assert entropy_interval(modes, successes, 24, bootstrap=500, seed=3) == (low, high)
    draws = np.random.default_rng(3).integers(0, 200, (500, 200))
    resampled = [normalized_entropy(modes[row][successes[row]], 24) for row in draws]
    estimate = normalized_entropy(modes[successes], 24)
    q_low, q_high = np.percentile(resampled, [2.5, 97.5])
    assert (low, high) == pytest.approx((2 * estimate - q_high, min(1.0, 2 * estimate - q_low)))
    assert entropy_interval([5] * 20, [True] * 20, 24) == (0.0, 0.0)
    assert entropy_interval([5] * 20, [False] * 20, 24) == (0.0, 0.0)
    assert all(math.isnan(v) for v in entropy_interval([], [], 24))


def test_an_unlabelled_success_counts_as_success_and_not_as_a_mode():
    """A success the task cannot label (mode -1) is in the success rate, not in the entropy."""
    outcomes = [EpisodeOutcome(True, 0, None), EpisodeOutcome(True, 1, None),
                EpisodeOutcome(True, -1, None), EpisodeOutcome(False, -1, "obstacle")]
    evaluation = ModeEvaluation.of(outcomes, [np.zeros((2, 2))] * 4, n_modes=3, bootstrap=50)
    assert evaluation.success_rate == 0.75
    assert evaluation.mode_counts.tolist() == [1, 1, 0]
    assert evaluation.entropy == pytest.approx(math.log(2) / math.log(3))
    assert evaluation.summary()["crashes"] == 1
    # the interval drops the unlabelled success as it drops the failure
    assert entropy_interval([0, 1, -1, 2], [True, True, True, False], 3, bootstrap=50) == \
        entropy_interval([0, 1, 2, 2], [True, True, False, False], 3, bootstrap=50)


class Steady:
    """Pushes every env with the same action; counts its calls and episode starts."""

    def __init__(self):
        self.starts = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        self.starts.append(bool(np.all(episode_start)))
        return np.ones(len(observation), dtype=np.int64), state


def cartpoles(n):
    return [gym.make("CartPole-v1") for _ in range(n)]


def test_lockstep_rollouts_end_each_episode_at_its_own_step():
    """CartPole pushed right ends at different steps per start draw; each path stops there.

    The same envs, reused, give the same episodes: each is reset with its own seed.
    """
    policy = Steady()
    envs = cartpoles(5)
    evaluation = evaluate_in_lockstep(
        policy, envs, seed=0, max_steps=200,
        position=lambda obs, info: np.array([obs[0], obs[2]]),
        outcome=lambda info, path: EpisodeOutcome(len(path) > 10, 0, None), n_modes=2,
        bootstrap=20)
    lengths = [len(p) for p in evaluation.paths]
    assert len(set(lengths)) > 1 and max(lengths) < 200
    # one predict per step of the longest episode, episode_start only at the first
    assert policy.starts == [True] + [False] * (max(lengths) - 2)
    again = evaluate_in_lockstep(
        Steady(), envs, seed=0, max_steps=200,
        position=lambda obs, info: np.array([obs[0], obs[2]]),
        outcome=lambda info, path: EpisodeOutcome(len(path) > 10, 0, None), n_modes=2,
        bootstrap=20)
    fresh = evaluate_in_lockstep(
        Steady(), cartpoles(5), seed=0, max_steps=200,
        position=lambda obs, info: obs[[0, 2]],
        outcome=lambda info, path: EpisodeOutcome(len(path) > 10, 0, None), n_modes=2,
        bootstrap=20)
    for a, b, c in zip(again.paths, evaluation.paths, fresh.paths, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    # a position that is a view of the observation is copied, not aliased: the cart moves
    assert np.ptp(evaluation.paths[0][:, 0]) > 0
    with pytest.raises(ValueError, match="at least one env"):
        evaluate_in_lockstep(policy, [], 0, 10, lambda o, i: o[:2],
                             lambda i, p: EpisodeOutcome(True, 0, None), 2)
