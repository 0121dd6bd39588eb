"""The trainers' learning-rate schedules against their closed forms."""

import math

import numpy as np
import pytest
import torch

from snn_policy import MDN, SNN, EMTrainer, RecurrentSNN, SMCEMTrainer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def points(n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    return x, np.where(rng.random((n, 1)) < 0.5, 0.5, -0.5).astype(np.float32)


def cosine(lr: float, epochs: int, annealed: int) -> list[float]:
    """Epoch e (1-based) runs at lr through epoch annealed + 1, then decays by a cosine."""
    return [lr if e - 1 <= annealed else
            lr * (1 + math.cos(math.pi * (e - 1 - annealed) / (epochs - annealed))) / 2
            for e in range(1, epochs + 1)]


def test_the_constant_schedule_keeps_lr():
    x, y = points()
    history = EMTrainer(lr=5e-3, seed=0, lr_schedule="constant").fit(
        SNN(1, 1, (8,), (2,)), x, y, epochs=3, progress=False)
    assert history.learning_rate == [5e-3] * 3


@pytest.mark.parametrize("make", [lambda: SNN(1, 1, (8,), (2,)), lambda: MDN(1, 1, (8,), 4)],
                         ids=["SNN", "MDN"])
def test_the_default_cosine_schedule_holds_lr_through_the_annealing_then_decays(make):
    x, y = points()
    torch.manual_seed(0)
    model = make()
    history = EMTrainer(lr=1e-2, seed=0).fit(model, x, y, epochs=6, progress=False)
    # The default annealing covers round(0.5 * 6) = 3 epochs; 1e-12: float round-off.
    assert history.learning_rate == pytest.approx(cosine(1e-2, 6, 3), rel=1e-12)
    assert history.learning_rate[4:] == pytest.approx([0.75e-2, 0.25e-2], rel=1e-12)


def test_without_annealing_the_cosine_runs_over_every_epoch():
    x, y = points()
    history = EMTrainer(lr=1e-2, seed=0, lr_schedule="cosine").fit(
        SNN(1, 1, (8,), (0,)), x, y, epochs=4, progress=False)  # no units: not annealed
    assert history.learning_rate == pytest.approx(cosine(1e-2, 4, 0), rel=1e-12)
    assert history.learning_rate[2] == pytest.approx(0.5e-2, rel=1e-12)


def test_the_sequence_trainer_decays_by_default():
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((8, 5, 1)).astype(np.float32)
    actions = rng.standard_normal((8, 5, 1)).astype(np.float32)
    torch.manual_seed(0)
    history = SMCEMTrainer(n_samples=4, lr=2e-3, seed=0, annealing=None).fit(
        RecurrentSNN(1, 1, (4,), (2,)), obs, actions, epochs=3, progress=False)
    assert history.learning_rate == pytest.approx(cosine(2e-3, 3, 0), rel=1e-12)


def test_an_unknown_schedule_is_refused_by_name():
    with pytest.raises(ValueError,
                       match=r"lr_schedule must be one of \('constant', 'cosine'\), got 'linear'"):
        EMTrainer(lr_schedule="linear")
