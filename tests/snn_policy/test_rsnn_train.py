"""SMC-EM training: exact gradients, reduction to feed-forward EM, sequences, reproducibility."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from snn_policy import SNN, EMTrainer, RecurrentSNN, RecurrentSNNPolicy, SMCEMTrainer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_sequences(n: int, steps: int, seed: int, obs_dim: int = 2, act_dim: int = 2):
    """Float64 inputs (n, T, obs_dim), targets (n, T, act_dim), full precisions (n, T, d, d)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, steps, obs_dim))
    u = rng.normal(size=(n, steps, act_dim))
    a = rng.normal(size=(n, steps, act_dim, act_dim))
    precisions = a @ np.swapaxes(a, -1, -2) + np.eye(act_dim)
    return x, u, precisions


def test_exact_em_gradient_equals_gradient_of_exact_sequence_likelihood():
    torch.manual_seed(0)
    net = RecurrentSNN(2, 2, (4, 3), (1, 1), activation="tanh").double()
    x, u, precisions = random_sequences(3, 3, seed=0)
    # With per-step precisions the model's own std is not in the likelihood.
    params = [p for name, p in net.named_parameters() if name != "log_std"]
    surrogate = SMCEMTrainer(exact=True).objective(net, x, u, precisions).surrogate.sum()
    em_grad = torch.autograd.grad(surrogate, params)
    exact = net.log_likelihood(x, u, n_samples=None, target_precisions=precisions).sum()
    ll_grad = torch.autograd.grad(exact, params)
    for a, b in zip(em_grad, ll_grad, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
    names = [name for name, _ in net.named_parameters() if name != "log_std"]
    assert dict(zip(names, em_grad, strict=True))["recurrent_layers.1.weight"].abs().sum() > 0

    # Independent check: central finite differences of the exact log-likelihood.
    rng = np.random.default_rng(1)
    directions = [torch.tensor(rng.normal(size=p.shape)) for p in params]
    slope = sum((g * d).sum() for g, d in zip(em_grad, directions, strict=True)).item()

    def shifted(step: float) -> float:
        with torch.no_grad():
            for p, d in zip(params, directions, strict=True):
                p.add_(step * d)
            value = net.log_likelihood(x, u, n_samples=None, target_precisions=precisions)
            for p, d in zip(params, directions, strict=True):
                p.sub_(step * d)
        return value.sum().item()

    assert (shifted(1e-6) - shifted(-1e-6)) / 2e-6 == pytest.approx(slope, rel=1e-6)


@pytest.mark.parametrize("resample", ["never", 0.5])
def test_sampled_smc_em_gradient_approaches_the_exact_gradient(resample):
    torch.manual_seed(1)
    net = RecurrentSNN(1, 1, (4,), (2,), output_std=0.5).double()
    x, u, _ = random_sequences(4, 3, seed=2, obs_dim=1, act_dim=1)
    params = list(net.parameters())
    exact_objective = SMCEMTrainer(exact=True).objective(net, x, u).surrogate.sum()
    exact = torch.cat([g.flatten() for g in torch.autograd.grad(exact_objective, params)])
    g = torch.Generator().manual_seed(0)
    trainer = SMCEMTrainer(n_samples=20000, resample=resample)
    sampled_objective = trainer.objective(net, x, u, generator=g).surrogate.sum()
    sampled = torch.cat([g.flatten() for g in torch.autograd.grad(sampled_objective, params)])
    assert (sampled - exact).norm() < 0.05 * exact.norm()


def test_without_recurrence_exact_training_is_feed_forward_em():
    """Sequences of a feed-forward network are independent steps: SMC-EM over sequences and
    EM over their steps take the same AdamW steps from the same start."""
    x, u, precisions = random_sequences(5, 4, seed=3)
    torch.manual_seed(4)
    snn = SNN(2, 2, (5, 4), (1, 1), activation="tanh", output_std="learned").double()
    rsnn = RecurrentSNN.from_snn(snn, recurrent=False)
    start = snn.output.weight.detach().clone()
    options = dict(lr=2e-2, weight_decay=1e-2, exact=True, seed=0)
    sequence_history = SMCEMTrainer(batch_size=5, **options).fit(
        rsnn, list(x), list(u), list(precisions), epochs=4, progress=False, normalize_inputs=True
    )
    step_history = EMTrainer(batch_size=20, **options).fit(
        snn, x.reshape(20, 2), u.reshape(20, 2), precisions.reshape(20, 2, 2), epochs=4,
        progress=False, normalize_inputs=True,
    )
    np.testing.assert_allclose(sequence_history.objective, step_history.objective, rtol=1e-10)
    np.testing.assert_allclose(
        sequence_history.train_log_likelihood, step_history.train_log_likelihood, rtol=1e-10
    )
    for name, value in snn.state_dict().items():
        torch.testing.assert_close(rsnn.state_dict()[name], value, rtol=1e-9, atol=1e-11)
    assert (snn.output.weight - start).abs().max() > 1e-3


def test_variable_length_trajectories_are_padded_and_masked():
    torch.manual_seed(5)
    net = RecurrentSNN(2, 2, (4,), (1,)).double()
    lengths = [3, 5, 2]
    rng = np.random.default_rng(6)
    obs = [rng.normal(size=(n, 2)) for n in lengths]
    actions = [rng.normal(size=(n, 2)) for n in lengths]
    precisions = [np.tile(np.eye(2) * 4.0, (n, 1, 1)) for n in lengths]
    trainer = SMCEMTrainer(exact=True, validation_samples=None)
    together = trainer.objective(net, obs, actions, precisions)
    for i in range(3):
        alone = trainer.objective(net, obs[i : i + 1], actions[i : i + 1], precisions[i : i + 1])
        torch.testing.assert_close(together.log_likelihood[i], alone.log_likelihood[0])
        torch.testing.assert_close(together.surrogate[i], alone.surrogate[0])
    # Diagonal precisions as (T_i, d) give the same as their full matrices.
    diagonal = trainer.objective(net, obs, actions, [np.full((n, 2), 4.0) for n in lengths])
    torch.testing.assert_close(diagonal.log_likelihood, together.log_likelihood)
    # Mean log-likelihood per step: the sum over sequences over the 10 real steps.
    value = trainer.evaluate(net, obs, actions, precisions)
    assert value == pytest.approx(together.log_likelihood.sum().item() / 10)


def test_fit_normalizes_over_real_steps_and_improves_the_likelihood():
    rng = np.random.default_rng(7)
    obs = [rng.normal(3.0, 2.0, size=(n, 3)) for n in (20, 12, 16, 20)]
    actions = [np.tanh(o[:, :2] - 3.0) for o in obs]
    torch.manual_seed(8)
    net = RecurrentSNN(3, 2, (8,), (1,), log_std_init=-1.0)
    trainer = SMCEMTrainer(n_samples=10, lr=2e-2, batch_size=2, unroll=8, seed=0)
    history = trainer.fit(net, obs, actions, epochs=8, progress=False, normalize_inputs=True,
                          validation=(obs, actions))
    steps = np.concatenate(obs)
    np.testing.assert_allclose(net.input_normalizer.mean, steps.mean(0), rtol=1e-5)
    np.testing.assert_allclose(net.input_normalizer.std, steps.std(0), rtol=1e-5)
    assert history.train_log_likelihood[-1] > history.train_log_likelihood[0] + 0.5
    assert history.validation_log_likelihood[-1] > history.validation_log_likelihood[0] + 0.5
    assert all(np.isfinite(history.objective)) and len(history.epoch_seconds) == 8


def test_training_is_reproducible_from_the_seed_and_one_window_is_whole_sequences():
    x, u, precisions = random_sequences(6, 6, seed=9)

    def run(seed: int, unroll: int | None) -> tuple[list[float], torch.Tensor]:
        torch.manual_seed(0)
        net = RecurrentSNN(2, 2, (6,), (2,))
        history = SMCEMTrainer(n_samples=8, batch_size=4, seed=seed, unroll=unroll).fit(
            net, x, u, precisions, epochs=2, progress=False
        )
        return history.objective, net.output.weight.detach().clone()

    first, second, other = run(7, None), run(7, None), run(8, None)
    assert first[0] == second[0] and torch.equal(first[1], second[1])
    assert first[0] != other[0]
    one_window = run(7, 6)
    assert one_window[0] == first[0] and torch.equal(one_window[1], first[1])
    windows = run(7, 2)
    assert not torch.equal(windows[1], first[1])


def test_validation_early_stopping_and_callback():
    x, u, _ = random_sequences(6, 5, seed=10, act_dim=1)
    torch.manual_seed(0)
    net = RecurrentSNN(2, 1, (6,), (1,))
    seen = []
    history = SMCEMTrainer(lr=0.2, n_samples=8, seed=0, validation_samples=16).fit(
        net, x, u, epochs=30, validation=(x[:3], u[:3]), early_stopping=2, progress=False,
        callback=lambda epoch, h: seen.append((epoch, len(h.objective))),
    )
    assert history.stopped_early and len(history.objective) < 30
    assert seen == [(e, e) for e in range(1, len(history.objective) + 1)]
    best = history.best_epoch
    assert history.validation_log_likelihood[best - 1] == max(history.validation_log_likelihood)
    value = SMCEMTrainer(n_samples=8, seed=0, validation_samples=16).evaluate(net, x[:3], u[:3])
    assert value == pytest.approx(history.validation_log_likelihood[best - 1], abs=1e-6)
    assert history.to_dict()["seed"] == 0


def test_smc_em_trains_a_recurrent_policy_from_observation_sequences():
    space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    policy = RecurrentSNNPolicy(space, gym.spaces.Box(-1, 1, (2,), np.float32),
                                hidden_sizes=(8,), stochastic_sizes=(1,))
    rng = np.random.default_rng(11)
    obs = [rng.normal(5.0, 3.0, size=(n, 3)).astype(np.float32) for n in (10, 7)]
    actions = [np.tanh(o[:, :2] - 5.0) for o in obs]
    covariances = [np.tile(np.eye(2) * 0.04, (len(o), 1, 1)) for o in obs]
    before = [p.detach().clone() for p in policy.rsnn.parameters()]
    history = SMCEMTrainer(n_samples=8, seed=0).fit(
        policy, obs, actions, [np.linalg.inv(c) for c in covariances], epochs=3,
        progress=False, normalize_inputs=True,
    )
    normalizer = policy.features_extractor.normalizer
    np.testing.assert_allclose(normalizer.mean, np.concatenate(obs).mean(0), rtol=1e-5)
    assert not torch.equal(policy.rsnn.input_normalizer.std, normalizer.std)
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.rsnn.parameters(),
                                                      strict=True))
    assert np.isfinite(history.train_log_likelihood).all()


def test_bad_arguments_get_clear_errors():
    net = RecurrentSNN(2, 1, (4,), (1,))
    x, u, _ = random_sequences(3, 4, seed=12, act_dim=1)
    trainer = SMCEMTrainer(n_samples=4)
    with pytest.raises(ValueError, match="unroll=None"):
        SMCEMTrainer(exact=True, unroll=10)
    with pytest.raises(ValueError, match="resample"):
        SMCEMTrainer(resample="sometimes")
    with pytest.raises(ValueError, match="lr must be a finite number > 0"):
        SMCEMTrainer(lr=0.0)
    with pytest.raises(TypeError, match="RecurrentSNN or RecurrentSNNPolicy"):
        trainer.fit(SNN(2, 1, (4,), (1,)), x, u, progress=False)
    with pytest.raises(ValueError, match=r"targets\[1\] has 3 rows but 4 were expected"):
        trainer.fit(net, list(x), [u[0], u[1, :3], u[2]], progress=False)
    with pytest.raises(ValueError, match="targets has 2 sequences, inputs has 3"):
        trainer.fit(net, list(x), list(u[:2]), progress=False)
    with pytest.raises(ValueError, match=r"inputs\[0\] must have shape \(N, 2\)"):
        trainer.fit(net, [x[0, :, :1], x[1], x[2]], list(u), progress=False)
    bad = x.copy()
    bad[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match=r"inputs\[2\] contains NaN"):
        trainer.fit(net, bad, u, progress=False)
    with pytest.raises(ValueError, match=r"target_precisions\[0\] must have shape \(4, 1, 1\)"):
        trainer.fit(net, x, u, [np.ones((3, 1, 1))] * 3, progress=False)
    with pytest.raises(ValueError, match="validation must be"):
        trainer.fit(net, x, u, validation=(x,), progress=False)
    with pytest.raises(ValueError, match="early_stopping needs validation"):
        trainer.fit(net, x, u, early_stopping=2, progress=False)
    with pytest.raises(ValueError, match="non-empty list"):
        trainer.fit(net, [], [], progress=False)
