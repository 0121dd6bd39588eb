"""A diverging run or an unusable validation set fails loudly and leaves the model as it was."""

import math

import numpy as np
import pytest
import torch

from snn_policy import MDN, SNN, EMTrainer, RecurrentSNN, SMCEMTrainer
from snn_policy.collapse import COLLAPSE_EPOCHS

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def points(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 2)).astype(np.float32)
    return x, np.tanh(x[:, :1] + 0.1 * rng.standard_normal((n, 1))).astype(np.float32)


def weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def made_optimizers(monkeypatch) -> list[torch.optim.Optimizer]:
    """The AdamW optimizers the trainer makes from now on (their rates to raise by hand)."""
    optimizers = []
    original = torch.optim.AdamW.__init__

    def remember(self, *args, **kwargs):
        original(self, *args, **kwargs)
        optimizers.append(self)

    monkeypatch.setattr(torch.optim.AdamW, "__init__", remember)
    return optimizers


# No annealing and no output initialization, so that the weights before the first epoch are
# the constructor's, which the test can copy.
PLAIN = {"annealing": None, "init_output": False}
# The paper's layout, whose learned std lets a step of 1e6 make the likelihood non-finite (the
# default's predicted std is clamped, so such a step leaves a finite collapse, tested below).
PAPER = {"activation": "sigmoid", "output_std": "learned"}


@pytest.mark.parametrize("batch_size", [200, 50])  # one step per epoch, and several
def test_a_diverging_step_raises_and_restores_the_weights(batch_size):
    x, y = points()
    torch.manual_seed(0)
    model = SNN(2, 1, (8, 8), (0, 2), **PAPER)
    before = weights(model)
    epochs = []
    trainer = EMTrainer(lr=1e6, batch_size=batch_size, seed=0, **PLAIN)
    with pytest.raises(FloatingPointError, match="diverged in epoch 1"):
        trainer.fit(model, x, y, epochs=3, progress=False,
                    callback=lambda epoch, history: epochs.append(epoch))
    assert epochs == []
    assert same_weights(weights(model), before)
    assert math.isfinite(trainer.evaluate(model, x, y))


def test_a_later_divergence_keeps_the_last_good_epoch(monkeypatch):
    """Epoch 1 trains at a sane rate; the callback then raises the optimizer's rate (as a
    user's schedule might), and epoch 2 diverges: the model keeps epoch 1's weights."""
    optimizers = made_optimizers(monkeypatch)
    x, y = points()
    torch.manual_seed(0)
    model = SNN(2, 1, (8, 8), (0, 2), **PAPER)
    after_first = {}

    def raise_the_rate(epoch, history):
        after_first.update(weights(model))
        for group in optimizers[-1].param_groups:
            group["lr"] = 1e6

    with pytest.raises(FloatingPointError, match="diverged in epoch 2"):
        EMTrainer(lr=1e-3, batch_size=50, seed=0, **PLAIN).fit(
            model, x, y, epochs=3, progress=False, callback=raise_the_rate)
    assert same_weights(weights(model), after_first)


def test_a_collapse_that_stays_finite_raises_and_keeps_the_last_good_epoch(monkeypatch):
    """The issue's case: after one sane epoch the rate goes to 1e8 for an epoch. The weights
    stay finite and so does the log-likelihood, but it falls from about -1.3 to about -3e7
    nats per point: that is a collapse, not training, and the model keeps epoch 1's
    weights. (Before the check, fit returned the collapsed model.)"""
    optimizers = made_optimizers(monkeypatch)
    x, y = points()
    torch.manual_seed(0)
    model = SNN(2, 1, (8, 8), (0, 2), activation="tanh")
    after_first, seen = {}, {}

    def raise_the_rate(epoch, history):
        if epoch == 1:  # (the callback also runs after epoch 2, which is watched, see below)
            after_first.update(weights(model))
            seen["ll"] = history.train_log_likelihood[-1]
        for group in optimizers[-1].param_groups:
            group["lr"] = 1e8

    trainer = EMTrainer(lr=3e-3, batch_size=100, seed=0, lr_schedule="constant")
    with pytest.raises(FloatingPointError, match=r"diverged in epoch 2.*fell from"):
        trainer.fit(model, x, y, epochs=2, progress=False, callback=raise_the_rate)
    assert same_weights(weights(model), after_first)
    assert trainer.evaluate(model, x, y) > -5.0  # epoch 1's sane fit (the collapse: < -10)


def test_a_collapse_that_lasts_raises_once_the_fit_has_not_recovered(monkeypatch):
    """The rate is 1e8 for epoch 2 only, then the trainer's own again. The step throws the
    weights to about 1e8, the units saturate, and the fit stays where it fell (about -20 nats
    per point, epoch after epoch): after `COLLAPSE_EPOCHS` epochs of that the fall is raised
    as the collapse of epoch 2, and the model gets epoch 1's weights back."""
    optimizers = made_optimizers(monkeypatch)
    x, y = points()
    torch.manual_seed(0)
    model = SNN(2, 1, (8, 8), (0, 2), activation="tanh")
    after_first, epochs = {}, []

    def spike_once(epoch, history):
        epochs.append(epoch)
        if epoch == 1:
            after_first.update(weights(model))
        for group in optimizers[-1].param_groups:
            group["lr"] = 1e8 if epoch == 1 else 3e-3

    trainer = EMTrainer(lr=3e-3, batch_size=100, seed=0, lr_schedule="constant")
    with pytest.raises(FloatingPointError, match=r"diverged in epoch 2 .*fell from.*still at"):
        trainer.fit(model, x, y, epochs=COLLAPSE_EPOCHS + 4, progress=False,
                    callback=spike_once)
    assert epochs == list(range(1, COLLAPSE_EPOCHS + 1))  # trained on through the watch
    assert same_weights(weights(model), after_first)


def test_a_dip_that_climbs_back_is_not_a_collapse(monkeypatch):
    """Precise targets (precision 1000, as the Avoiding task's) and a rate of 0.3 for one
    epoch: the fit falls from about -10 to below -100 nats per point, which one epoch's rule
    calls a collapse, and climbs back within a few epochs at the trainer's own rate, as the
    Avoiding task's MDN fits do. Training goes on to the last epoch. (Before the watch, fit
    raised in the spiking epoch.)"""
    optimizers = made_optimizers(monkeypatch)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 2)).astype(np.float32)
    side = np.where(rng.random(400) < 0.5, 1.0, -1.0)[:, None]
    y = (side * np.tanh(x[:, :1]) + 0.05 * rng.standard_normal((400, 1))).astype(np.float32)
    precisions = np.full((400, 1), 1000.0, np.float32)
    torch.manual_seed(0)
    model = MDN(2, 1, (16, 16), 4, activation="tanh")
    trainer = EMTrainer(lr=3e-3, batch_size=50, seed=0, lr_schedule="constant", **PLAIN)
    fit = {}

    def spike_once(epoch, history):
        for group in optimizers[-1].param_groups:
            group["lr"] = 0.3 if epoch == 4 else 3e-3
        fit[epoch] = trainer.evaluate(model, x, y, precisions)

    history = trainer.fit(model, x, y, target_precisions=precisions, epochs=20,
                          progress=False, callback=spike_once)
    assert len(history.train_log_likelihood) == 20
    # The fall is far past one epoch's rule (10 nats and ten times its size; margins of
    # 10x and more), and the end is far above where it fell.
    from snn_policy.training import collapsed
    assert collapsed(fit[4], fit[5]) and fit[5] < -100.0
    assert fit[20] > fit[5] / 4


def test_ordinary_noisy_training_never_trips_the_collapse_check():
    # Small batches at a high rate for many epochs: the fit fluctuates, and trains to the end.
    x, y = points(400)
    torch.manual_seed(1)
    model = SNN(2, 1, (16, 16), (0, 4))
    history = EMTrainer(lr=3e-2, batch_size=10, seed=1).fit(model, x, y, epochs=20,
                                                           progress=False)
    assert len(history.train_log_likelihood) == 20


@pytest.mark.parametrize(("before", "after", "expected"), [
    (1.0, -8.0, False),     # 9 nats: within the absolute margin
    (1.0, -40.0, True),     # the collapse
    (-40.0, -115.0, False),  # an MLP's first epoch on precise data: noise, not a collapse
    (-100.0, -1200.0, True),  # more than ten times its size
    (-1.4, -3e7, True),
    (-2.0, 50.0, False),    # a rise is never a collapse
])
def test_the_collapse_rule(before, after, expected):
    from snn_policy.training import collapsed
    assert collapsed(before, after) is expected


@pytest.mark.parametrize(("before", "fell_to", "after", "expected"), [
    (1.9, -58.0, -31.0, True),   # an MDN's dip on Avoiding: 60 nats down (19 allowed), back
    (1.9, -58.0, -40.0, False),  # not yet: the geometric mean of 60 and 19 is 33.8 nats
    (-1.1, -6e18, -6e16, False),  # a blow-up that has climbed 99% of the way in nats
    (-1.1, -6e18, -2.0, True),
])
def test_a_fall_is_over_halfway_back_on_a_log_scale(before, fell_to, after, expected):
    from snn_policy.collapse import climbed_back
    assert climbed_back(before, fell_to, after) is expected


def test_a_diverging_recurrent_step_raises_and_restores_the_weights():
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((8, 6, 2)).astype(np.float32)
    actions = np.tanh(obs[..., :1]).astype(np.float32)
    torch.manual_seed(0)
    model = RecurrentSNN(2, 1, (8,), (2,))
    before = weights(model)
    with pytest.raises(FloatingPointError, match="diverged in epoch 1"):
        SMCEMTrainer(lr=1e6, batch_size=8, seed=0, **PLAIN).fit(
            model, obs, actions, epochs=2, progress=False)
    assert same_weights(weights(model), before)


@pytest.mark.parametrize("lr", [math.inf, math.nan, -1.0, 0.0])
def test_unusable_learning_rates_are_refused_at_construction(lr):
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        EMTrainer(lr=lr)
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        SMCEMTrainer(lr=lr)


def test_a_validation_set_that_cannot_be_evaluated_fails_before_the_first_epoch():
    """14 Bernoulli bits exceed max_enumeration_bits=12, so the exact held-out likelihood
    (validation_samples=None) is impossible: that must be said before any training."""
    x, y = points()
    torch.manual_seed(0)
    model = SNN(2, 1, (16,), (14,))
    before = weights(model)
    epochs = []
    with pytest.raises(ValueError, match="max_enumeration_bits"):
        EMTrainer(seed=0, **PLAIN).fit(model, x, y, epochs=2, validation=(x, y),
                                       progress=False,
                                       callback=lambda epoch, history: epochs.append(epoch))
    assert epochs == []
    assert same_weights(weights(model), before)
