"""EM finds the modes of one-to-many data with its defaults (fast versions of
``benchmarks/em_modes.py``), and the annealing's pieces against their definitions."""

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces

from snn_policy import SNN, EMTrainer, SNNPolicy
from snn_policy.annealing import OutputAnnealing, annealed_factor, factor_variances

pytestmark = pytest.mark.usefixtures("one_torch_thread")

NOISE = 0.03


def two_modes(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """x carries no information; y = +-0.5 with equal probability, plus N(0, 0.03^2)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.05, 0.05, (n, 1))
    y = np.where(rng.random(n) < 0.5, 0.5, -0.5) + NOISE * rng.standard_normal(n)
    return x.astype(np.float32), y[:, None].astype(np.float32)


# log p(y) of the true density, nats per point: log N(0; 0, 0.03^2) - log 2 (the modes are
# 33 noise stds apart, so they do not overlap), less the noise's average 1/2.
TRUE_NATS = -math.log(NOISE * math.sqrt(2 * math.pi)) - math.log(2) - 0.5


def mode_statistics(samples: np.ndarray) -> tuple[float, float]:
    """The share of samples farther than 4 noise stds from both modes, and the share right."""
    between = float(np.mean(np.abs(np.abs(samples) - 0.5) > 4 * NOISE))
    return between, float(np.mean(samples > 0))


@pytest.mark.parametrize("with_precisions", [False, True])
def test_the_default_trainer_finds_both_modes(with_precisions):
    x, y = two_modes(1500, seed=1)
    x_test, y_test = two_modes(2000, seed=2)
    torch.manual_seed(1)
    net = SNN(1, 1, (16, 16), (0, 2))
    precisions = np.full((1500, 1), NOISE**-2) if with_precisions else None
    trainer = EMTrainer(lr=3e-3, batch_size=100, seed=1)
    trainer.fit(net, x, y, precisions, epochs=40, progress=False)
    # 0.1 nats: the targets of the benchmark; the truth is at TRUE_NATS = 1.39.
    assert trainer.evaluate(net, x_test, y_test) > TRUE_NATS - 0.1
    # The learned std was either fitted (no precisions) or set from the precisions.
    assert net.log_std.exp().item() == pytest.approx(NOISE, rel=0.2)
    with torch.no_grad():
        samples = net.sample(torch.as_tensor(x_test), 1,
                             generator=torch.Generator().manual_seed(0))
    between, right = mode_statistics(samples[0, :, 0].numpy())
    assert between < 0.05
    assert abs(right - 0.5) < 0.15


def test_without_annealing_and_data_driven_init_em_stays_at_one_gaussian():
    # What the defaults fix: the symmetric saddle, the single Gaussian N(0, 0.5^2) at
    # -log(0.5 sqrt(2 pi e)) = -0.73 nats per point, with a fifth of the samples between.
    x, y = two_modes(1500, seed=1)
    torch.manual_seed(1)
    net = SNN(1, 1, (16, 16), (0, 2))
    trainer = EMTrainer(lr=3e-3, batch_size=100, seed=1, annealing=None, init_output=False)
    trainer.fit(net, x, y, epochs=40, progress=False)
    single_gaussian = -math.log(0.5 * math.sqrt(2 * math.pi * math.e))
    assert trainer.evaluate(net, x, y) == pytest.approx(single_gaussian, abs=0.05)


def test_an_snn_policy_samples_with_the_demonstrations_noise():
    x, y = two_modes(1500, seed=3)
    box = spaces.Box(-1.0, 1.0, (1,), np.float32)
    torch.manual_seed(3)
    policy = SNNPolicy(box, box, lambda _: 3e-4, hidden_sizes=(16, 16), stochastic_sizes=(0, 2))
    # Precisions that overstate the noise 2x (as exploration covariances do): the trainer fits
    # their scale, c ~ 4 (15%: a 40-epoch fit of 1,500 points), and samples at the true noise.
    variances = np.full((1500, 1), (2 * NOISE) ** 2)
    history = EMTrainer(lr=3e-3, batch_size=100, seed=3).fit(
        policy, x, y, 1 / variances, epochs=40, progress=False)
    assert history.precision_scale == pytest.approx(4.0, rel=0.15)
    # The std is set from the covariances given and their fitted scale (not its initial
    # exp(0) = 1): sqrt(mean variance / c), exactly.
    expected = 2 * NOISE / math.sqrt(history.precision_scale)
    assert policy.log_std.exp().item() == pytest.approx(expected, rel=1e-5)
    actions = policy.predict(np.zeros((2000, 1), np.float32), deterministic=False)[0][:, 0]
    between, right = mode_statistics(actions)
    assert between < 0.05
    assert abs(right - 0.5) < 0.15


def test_annealed_factor_adds_the_scale_to_the_covariance():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 3, 3))
    precision = torch.as_tensor(a @ a.transpose(0, 2, 1) + 3 * np.eye(3))
    scale = torch.tensor([0.2, 0.5, 1.0], dtype=torch.float64)
    full = annealed_factor(torch.linalg.cholesky(precision), scale, torch.Size([6, 3]))
    expected = torch.linalg.inv(torch.linalg.inv(precision) + torch.diag(scale**2))
    torch.testing.assert_close(full @ full.mT, expected)  # float64 round-off only
    diagonal = torch.as_tensor(rng.uniform(1, 4, (6, 3)))
    got = annealed_factor(diagonal, scale, torch.Size([6, 3]))
    torch.testing.assert_close(got, (diagonal**-2 + scale**2) ** -0.5)
    # Without precisions the likelihood's std is the scale alone.
    none = annealed_factor(None, scale, torch.Size([6, 3]))
    torch.testing.assert_close(none, (1 / scale).expand(6, 3))
    torch.testing.assert_close(factor_variances(torch.linalg.cholesky(precision), full=True),
                               torch.diagonal(torch.linalg.inv(precision), dim1=-2, dim2=-1))


def test_the_schedule_falls_geometrically_then_ends():
    schedule = OutputAnnealing(fraction=0.5, ratio=16.0)
    std = torch.tensor([2.0])
    scales = [schedule.scale(e, 10, std) for e in range(1, 11)]
    assert [s is None for s in scales] == [False] * 5 + [True] * 5
    np.testing.assert_allclose([float(s) for s in scales[:5]], 2.0 * 16.0 ** (-np.arange(5) / 5))
    assert OutputAnnealing(fraction=0.0).annealed_epochs(10) == 0
    with pytest.raises(ValueError, match="fraction"):
        OutputAnnealing(fraction=1.0)
    with pytest.raises(ValueError, match="ratio"):
        OutputAnnealing(ratio=1.0)
    with pytest.raises(TypeError, match="OutputAnnealing"):
        EMTrainer(annealing=0.5)  # type: ignore[arg-type]


LEVELS, WEIGHTS = np.array([-0.6, 0.0, 0.6]), np.array([0.5, 0.3, 0.2])


def unequal_modes(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x carries no information; y at -0.6, 0 or 0.6 with probabilities 0.5, 0.3 and 0.2."""
    rng = np.random.default_rng(seed)
    pick = rng.choice(3, n, p=WEIGHTS)
    y = LEVELS[pick] + NOISE * rng.standard_normal(n)
    x = rng.uniform(-0.05, 0.05, (n, 1))
    return x.astype(np.float32), y[:, None].astype(np.float32), pick


def test_units_before_a_deterministic_layer_match_unequal_mode_weights():
    """A fast version of the unequal-weights probe (``benchmarks/em_modes.py``).

    Its own draw of 1,000 points, and hidden (32, 32) tanh, which reached the weights from
    every one of 12 starts on that draw (the probe's (16, 16) sigmoid, from 9).
    """
    x, y, pick = unequal_modes(1000, seed=0)
    torch.manual_seed(0)
    net = SNN(1, 1, (32, 32), (3, 0), activation="tanh")
    trainer = EMTrainer(lr=3e-3, batch_size=100, seed=0)
    trainer.fit(net, x, y, epochs=200, progress=False)
    with torch.no_grad():
        samples = net.sample(torch.zeros(20_000, 1), 1, torch.Generator().manual_seed(0))[0, :, 0]
    nearest = (samples[:, None] - torch.as_tensor(LEVELS, dtype=samples.dtype)).abs()
    shares = np.bincount(nearest.argmin(1).numpy(), minlength=3) / len(samples)
    # A factorized Bernoulli prior reaches 0.5 / 0.3 / 0.2 only by grouping its 8
    # configurations; measured on 12 starts: every share within 0.01 of the data's own
    # (20,000 samples: standard errors below 0.004), none between the modes.
    np.testing.assert_allclose(shares, np.bincount(pick, minlength=3) / len(pick), atol=0.02)
    assert float((nearest.min(1).values > 4 * NOISE).float().mean()) < 0.01
    sq = ((y - LEVELS[None]) / NOISE) ** 2
    true = float(np.mean(np.log((WEIGHTS * np.exp(-0.5 * sq)).sum(1)))
                 - math.log(NOISE * math.sqrt(2 * math.pi)))
    # The fit's training nats against the true density's, 1,000 points: within 0.02.
    assert abs(trainer.evaluate(net, x, y) - true) < 0.02
