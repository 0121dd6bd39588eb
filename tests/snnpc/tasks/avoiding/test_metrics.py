"""D3IL's Avoiding metrics: the entropy against hand values and D3IL's formula, test rollouts."""

import math

import numpy as np
import pytest

from avoiding_gym import START_POSITION
from snnpc.evaluation import wilson_interval
from snnpc.tasks.avoiding import (
    ScriptedPolicy,
    behaviour_entropy,
    evaluate_policy,
    plot_paths,
)


def d3il_entropy(modes):
    """D3IL's avoiding_sim.py: one-hot gap bits per row, as binary numbers, counted."""
    bits = np.zeros((len(modes), 9))
    for i, mode in enumerate(modes):
        g1, rest = divmod(mode, 12)
        g2, g3 = divmod(rest, 4)
        bits[i, [g1, 2 + g2, 5 + g3]] = 1
    decimal = bits.dot(1 << np.arange(9))
    _, counts = np.unique(decimal, return_counts=True)
    p = counts / counts.sum()
    return -np.sum(p * (np.log(p) / np.log(24)))


def test_entropy_by_hand():
    assert behaviour_entropy(list(range(24)) * 3) == pytest.approx(1.0)
    assert behaviour_entropy([7] * 10) == 0.0
    assert behaviour_entropy([3, 17] * 5) == pytest.approx(math.log(2) / math.log(24))
    assert behaviour_entropy([]) == 0.0
    with pytest.raises(ValueError, match="modes"):
        behaviour_entropy([24])


def test_entropy_is_d3ils():
    rng = np.random.default_rng(0)
    for _ in range(5):
        modes = rng.integers(0, rng.integers(1, 25), 100).tolist()
        assert behaviour_entropy(modes) == pytest.approx(d3il_entropy(modes))


@pytest.fixture(scope="module")
def scripted():
    return evaluate_policy(ScriptedPolicy(seed=0), n_rollouts=48, seed=0, bootstrap=200)


def test_evaluating_the_scripted_policy(scripted):
    assert scripted.n_rollouts == 48 and scripted.success_rate == 1.0
    assert scripted.success_interval == wilson_interval(48, 48)
    assert scripted.mode_counts.sum() == 48 and (scripted.modes >= 0).all()
    assert scripted.entropy == pytest.approx(behaviour_entropy(scripted.modes))
    assert scripted.entropy > 0.8
    # The plug-in entropy is biased low (48 rollouts for 24 modes); the basic bootstrap's
    # interval corrects for it and holds the uniform policy's true entropy, 1.
    low, high = scripted.entropy_interval
    assert scripted.entropy < low < high == 1.0
    for path in scripted.paths:
        np.testing.assert_array_equal(path[0], START_POSITION)
        assert path[-1, 1] > 0.35
    summary = scripted.summary()
    assert summary["score"] == pytest.approx(0.8 + 0.2 * scripted.entropy)
    assert summary["crashes"] == 0


def test_evaluation_is_seeded(scripted):
    again = evaluate_policy(ScriptedPolicy(seed=0), n_rollouts=48, seed=0, bootstrap=200)
    np.testing.assert_array_equal(again.modes, scripted.modes)
    assert again.entropy_interval == scripted.entropy_interval
    for a, b in zip(again.paths, scripted.paths, strict=True):
        np.testing.assert_array_equal(a, b)


def test_one_mode_has_no_entropy():
    single = evaluate_policy(ScriptedPolicy(seed=1, modes=[14]), n_rollouts=12, seed=0,
                             bootstrap=50)
    assert single.success_rate == 1.0 and single.entropy == 0.0
    assert single.mode_counts[14] == 12


class TorchPolicy:
    """Random steps from torch's generator: no success, a crash or a timeout."""

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        import torch

        return 0.02 * torch.rand(len(observation), 2).numpy() - 0.01, state


def test_torch_draws_are_seeded_and_the_callers_generator_is_untouched():
    import torch

    torch.manual_seed(123)
    expected = torch.rand(1)
    torch.manual_seed(123)
    runs = [evaluate_policy(TorchPolicy(), n_rollouts=4, seed=7, bootstrap=10,
                            max_steps=20) for _ in range(2)]
    assert torch.rand(1) == expected
    np.testing.assert_array_equal(runs[0].paths[0], runs[1].paths[0])
    assert runs[0].success_rate == 0.0 and runs[0].entropy == 0.0


def test_plot_paths_writes_a_png(scripted, tmp_path):
    plot_paths({"scripted": scripted, "again": scripted}, tmp_path / "paths.png", max_paths=10)
    assert (tmp_path / "paths.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        plot_paths({}, tmp_path / "none.png")


@pytest.mark.parametrize("kwargs", [{"n_rollouts": 0}, {"max_steps": 1.5}])
def test_arguments_are_validated(kwargs):
    with pytest.raises(ValueError):
        evaluate_policy(ScriptedPolicy(), **kwargs)
