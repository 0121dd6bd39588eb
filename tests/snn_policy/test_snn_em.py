"""Generalized-EM training: exact gradients, fitting multi-modal data, reproducibility, errors."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from snn_policy import MDN, SNN, EMTrainer, NormalizedFlattenExtractor

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def two_mode_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """y = 0.5 x +- 1 (each branch with probability 1/2) + N(0, 0.1^2), x ~ U(-1, 1)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, 1))
    branch = rng.choice([-1.0, 1.0], size=(n, 1))
    y = 0.5 * x + branch + 0.1 * rng.normal(size=(n, 1))
    return x.astype(np.float32), y.astype(np.float32)


# True conditional log-likelihood of two_mode_data (branches 2 apart, 20 std: no overlap).
TWO_MODE_TRUE_LL = math.log(0.5) - math.log(0.1) - 0.5 * math.log(2 * math.pi) - 0.5


def test_exact_em_gradient_equals_gradient_of_exact_marginal_likelihood():
    torch.manual_seed(0)
    net = SNN(2, 2, (5, 4), (2, 1), activation="tanh").double()
    x = torch.randn(12, 2, dtype=torch.float64)
    y = torch.randn(12, 2, dtype=torch.float64)
    trainer = EMTrainer(exact=True)
    params = list(net.parameters())

    surrogate = trainer.objective(net, x, y).surrogate.mean()
    em_grad = torch.autograd.grad(surrogate, params)
    exact = net.log_likelihood(x, y, n_samples=None).mean()
    ll_grad = torch.autograd.grad(exact, params)
    for a, b in zip(em_grad, ll_grad, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)

    # Independent check: central finite differences of the exact marginal likelihood.
    rng = np.random.default_rng(0)
    directions = [torch.tensor(rng.normal(size=p.shape)) for p in params]
    slope = sum((g * d).sum() for g, d in zip(em_grad, directions, strict=True)).item()
    step = 1e-6

    def shifted(sign: float) -> float:
        with torch.no_grad():
            for p, d in zip(params, directions, strict=True):
                p.add_(sign * step * d)
            value = net.log_likelihood(x, y, n_samples=None).mean().item()
            for p, d in zip(params, directions, strict=True):
                p.sub_(sign * step * d)
        return value

    assert (shifted(1.0) - shifted(-1.0)) / (2 * step) == pytest.approx(slope, rel=1e-6)


def test_sampled_em_gradient_approaches_the_exact_gradient():
    torch.manual_seed(1)
    net = SNN(1, 1, (6,), (3,), output_std=0.3).double()
    x = torch.linspace(-1, 1, 8, dtype=torch.float64)[:, None]
    y = torch.sin(3 * x)
    params = list(net.parameters())
    exact = torch.autograd.grad(EMTrainer(exact=True).objective(net, x, y).surrogate.mean(), params)
    generator = torch.Generator().manual_seed(0)
    sampled_result = EMTrainer(n_samples=20000).objective(net, x, y, generator=generator)
    sampled = torch.autograd.grad(sampled_result.surrogate.mean(), params)
    flat_exact = torch.cat([g.flatten() for g in exact])
    flat_sampled = torch.cat([g.flatten() for g in sampled])
    assert (flat_sampled - flat_exact).norm() < 0.05 * flat_exact.norm()


def test_snn_fits_a_two_mode_dataset_that_an_mlp_cannot():
    x, y = two_mode_data(400, seed=0)
    x_test, y_test = two_mode_data(2000, seed=1)
    trainer = EMTrainer(n_samples=30, lr=2e-2, batch_size=50, seed=0)
    torch.manual_seed(0)
    snn = SNN(1, 1, (16, 16), (0, 1), activation="tanh", log_std_init=-1.0)
    mlp = SNN(1, 1, (16, 16), (0, 0), activation="tanh", log_std_init=-1.0)
    trainer.fit(snn, x, y, epochs=80, progress=False)
    trainer.fit(mlp, x, y, epochs=80, progress=False)
    snn_ll = snn.log_likelihood(x_test, y_test, n_samples=None).mean().item()
    mlp_ll = mlp.log_likelihood(x_test, y_test, n_samples=None).mean().item()
    # The best unimodal Gaussian has variance ~1 + 0.01: log-likelihood ~ -1.43.
    assert mlp_ll < -1.3
    assert snn_ll > TWO_MODE_TRUE_LL - 0.35
    draws = snn.sample(torch.zeros(1, 1), 400, generator=torch.Generator().manual_seed(0))
    assert (draws > 0.5).float().mean().item() > 0.25
    assert (draws < -0.5).float().mean().item() > 0.25
    assert mlp.sample(torch.zeros(1, 1), 400).abs().mean().item() < 1.5


def test_mdn_is_trained_by_maximum_likelihood_through_the_same_trainer():
    x, y = two_mode_data(400, seed=2)
    x_test, y_test = two_mode_data(2000, seed=3)
    torch.manual_seed(0)
    mdn = MDN(1, 1, (16, 16), 2, activation="tanh")
    history = EMTrainer(lr=1e-2, batch_size=50, seed=0).fit(
        mdn, x, y, epochs=60, validation=(x_test, y_test), progress=False
    )
    # Components are enumerated: the "estimate" is the exact log-likelihood.
    assert history.validation_log_likelihood[-1] > TWO_MODE_TRUE_LL - 0.2
    assert history.validation_log_likelihood[-1] == pytest.approx(
        mdn.log_likelihood(x_test, y_test).mean().item(), abs=1e-5
    )


def test_training_is_reproducible_from_the_seed():
    x, y = two_mode_data(200, seed=4)

    def run(seed: int) -> tuple[list[float], torch.Tensor]:
        torch.manual_seed(0)
        net = SNN(1, 1, (8,), (2,))
        history = EMTrainer(n_samples=10, batch_size=32, seed=seed).fit(
            net, x, y, epochs=3, progress=False
        )
        return history.objective, net.output.weight.detach().clone()

    first, second, other = run(7), run(7), run(8)
    assert first[0] == second[0] and torch.equal(first[1], second[1])
    assert first[0] != other[0]


def test_history_validation_early_stopping_and_callback():
    x, y = two_mode_data(200, seed=5)
    x_val, y_val = two_mode_data(200, seed=6)
    torch.manual_seed(0)
    net = SNN(1, 1, (8,), (2,))
    seen = []
    history = EMTrainer(lr=0.05, seed=0).fit(
        net,
        x,
        y,
        epochs=200,
        validation=(x_val, y_val),
        early_stopping=3,
        progress=False,
        callback=lambda epoch, hist: seen.append((epoch, len(hist.objective))),
    )
    n = len(history.objective)
    assert history.stopped_early and n < 200
    assert seen == [(e, e) for e in range(1, n + 1)]
    assert len(history.validation_log_likelihood) == len(history.train_log_likelihood) == n
    best = int(np.argmax(history.validation_log_likelihood)) + 1
    assert history.best_epoch == best and n == best + 3
    # The model ends with its best weights.
    final = net.log_likelihood(x_val, y_val, n_samples=None).mean().item()
    assert final == pytest.approx(max(history.validation_log_likelihood), abs=1e-5)
    assert set(history.to_dict()) >= {"objective", "validation_log_likelihood", "seed"}


def test_decoupled_weight_decay_shrinks_weights_but_not_biases():
    x = np.random.default_rng(0).normal(size=(64, 2)).astype(np.float32)
    y = np.zeros((64, 1), np.float32)
    torch.manual_seed(0)
    net = SNN(2, 1, (4,), (0,), output_std=1.0)
    with torch.no_grad():
        net.layers[0].linear.bias.fill_(0.5)
        net.output.weight.zero_()
        net.output.bias.zero_()
    weight = net.layers[0].linear.weight.detach().clone()
    EMTrainer(lr=0.1, weight_decay=0.5, batch_size=64, max_grad_norm=None,
              lr_schedule="constant").fit(net, x, y, epochs=10, progress=False)
    # The prediction is exactly the target: no data gradient anywhere, only the decay.
    torch.testing.assert_close(net.layers[0].linear.weight, weight * (1 - 0.1 * 0.5) ** 10)
    torch.testing.assert_close(net.layers[0].linear.bias, torch.full((4,), 0.5))
    assert torch.count_nonzero(net.output.weight) == 0


def test_target_precisions_replace_the_model_std():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 2)).astype(np.float32)
    y = rng.normal(size=(30, 2)).astype(np.float32)
    diag = rng.uniform(0.5, 3.0, size=(30, 2))
    full = np.stack([np.diag(d) for d in diag])
    torch.manual_seed(0)
    net = SNN(2, 2, (6,), (2,))
    trainer = EMTrainer(exact=True)
    by_diag = trainer.objective(net, x, y, diag).log_likelihood
    by_full = trainer.objective(net, x, y, full).log_likelihood
    torch.testing.assert_close(by_diag, by_full)
    log_w, means, _ = net.mixture(x)
    normal = torch.distributions.Normal(means, torch.tensor(diag[:, None, :] ** -0.5))
    expected = torch.logsumexp(log_w + normal.log_prob(torch.tensor(y)[:, None]).sum(-1), 1)
    torch.testing.assert_close(by_full, expected.detach().float())
    history = trainer.fit(net, x, y, full, epochs=2, validation=(x, y, full), progress=False)
    assert np.isfinite(history.validation_log_likelihood).all()


def test_sb3_gaussian_policy_trains_its_actor_only():
    obs_space = gym.spaces.Box(-10, 10, (3,), np.float32)
    act_space = gym.spaces.Box(-5, 5, (2,), np.float32)
    torch.manual_seed(0)
    policy = ActorCriticPolicy(
        obs_space,
        act_space,
        lambda _: 3e-4,
        net_arch=dict(pi=[16], vf=[16]),
        features_extractor_class=NormalizedFlattenExtractor,
    )
    rng = np.random.default_rng(0)
    obs = rng.normal(3.0, 2.0, size=(500, 3)).astype(np.float32)
    actions = (obs @ np.array([[1.0, 0.0], [0.5, -1.0], [0.0, 0.3]]) * 0.3 - 1.0).astype(
        np.float32
    ) + 0.05 * rng.normal(size=(500, 2)).astype(np.float32)
    value_before = {k: v.clone() for k, v in policy.state_dict().items() if "value" in k}
    # 80 epochs: Adam moves SB3's log std (starting at 0) by about lr per step, and the
    # default cosine decay halves the rate on average (40 epochs left the std at 0.24).
    EMTrainer(lr=1e-2, batch_size=50, seed=0).fit(
        policy, obs, actions, epochs=80, normalize_inputs=True, progress=False
    )
    for key, value in value_before.items():
        assert torch.equal(policy.state_dict()[key], value), key
    extractor = policy.pi_features_extractor
    torch.testing.assert_close(extractor.normalizer.mean, torch.tensor(obs.mean(0)))
    predicted, _ = policy.predict(obs[:100], deterministic=True)
    assert np.abs(predicted - actions[:100]).mean() < 0.1
    assert torch.exp(policy.log_std).max().item() < 0.2  # maximum likelihood std


def test_clear_errors():
    net = SNN(2, 1, (4,), (2,))
    trainer = EMTrainer()
    x, y = np.zeros((10, 2), np.float32), np.zeros((10, 1), np.float32)
    with pytest.raises(ValueError, match="targets has 9 rows but 10"):
        trainer.fit(net, x, y[:9], progress=False)
    with pytest.raises(ValueError, match=r"validation inputs must have shape \(N, 2\)"):
        trainer.fit(net, x, y, validation=(np.zeros((4, 3)), np.zeros((4, 1))), progress=False)
    bad = y.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"targets contains NaN.*row 3"):
        trainer.fit(net, x, bad, progress=False)
    with pytest.raises(ValueError, match="not positive definite"):
        trainer.fit(net, x, y, target_precisions=-np.ones((10, 1, 1)), progress=False)
    with pytest.raises(ValueError, match="early_stopping needs validation"):
        trainer.fit(net, x, y, early_stopping=2, progress=False)
    with pytest.raises(ValueError, match="14 stochastic units"):
        EMTrainer(exact=True).fit(SNN(2, 1, (14,), (14,)), x, y, progress=False)
    with pytest.raises(TypeError, match="EMTrainer trains SNN, MDN, SNNPolicy"):
        trainer.fit(torch.nn.Linear(2, 1), x, y, progress=False)
    with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
        EMTrainer(n_samples=0)
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        EMTrainer(lr=-1.0)
    policy = ActorCriticPolicy(
        gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (1,)), lambda _: 1e-3
    )
    with pytest.raises(ValueError, match="needs the policy's features extractor"):
        trainer.fit(policy, x, y, normalize_inputs=True, progress=False)
