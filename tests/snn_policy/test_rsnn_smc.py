"""Recurrent SNN and its particle filter against exact enumeration of every stochastic path."""

import math

import numpy as np
import pytest
import torch

from snn_policy import SNN, RecurrentSNN
from snn_policy.smc import particle_filter, resample_threshold, systematic_resample

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_problem(seed: int = 0, steps: int = 3):
    """A 2-unit recurrent SNN (k = 2: 2^(2 T) paths) with a posterior far from its prior, and
    one sequence drawn from it (float64)."""
    torch.manual_seed(seed)
    net = RecurrentSNN(2, 1, (3, 3), (1, 1), activation="tanh", output_std=0.3,
                       persistence=0.0).double()  # random recurrent weights only
    with torch.no_grad():
        net.output.weight.mul_(4.0)
        for layer in net.recurrent_layers:
            layer.weight.mul_(3.0)
    x = torch.randn(1, steps, 2, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    state, targets = None, []
    for t in range(steps):
        step = net.step(x[:, t], state, generator=g)
        state = step.state
        targets.append(step.means + 0.3 * torch.randn(step.means.shape, generator=g,
                                                       dtype=torch.float64))
    return net, x, torch.stack(targets, dim=1).detach()


def brute_force(net, x, u):
    """log p(h) and log p(u | h) of each of the 2^(2 T) paths, one path at a time, ``(S,)``."""
    steps = x.shape[1]
    std = net.log_std.exp().item()
    log_prior, log_lik = [], []
    for code in range(2 ** (2 * steps)):
        state, prior, lik = None, 0.0, 0.0
        for t in range(steps):
            bits = torch.tensor(
                [[(code >> (2 * t + j)) & 1 for j in range(2)]], dtype=torch.float64
            )
            # uniform 0 (bit 1) or just below 1 (bit 0) selects the bit.
            step = net.step(x[:, t], state, uniforms=(1 - bits) * (1 - 1e-12))
            assert torch.equal(net.stochastic_states(step.state), bits)
            residual = ((u[:, t] - step.means) / std).square().sum().item()
            lik += -0.5 * residual - math.log(std) - 0.5 * math.log(2 * math.pi)
            prior += step.log_prob.sum().item()
            state = step.state
        log_prior.append(prior)
        log_lik.append(lik)
    return torch.tensor(log_prior, dtype=torch.float64), torch.tensor(log_lik, dtype=torch.float64)


def test_exact_enumeration_covers_every_path_once():
    net, x, u = tiny_problem()
    exact = net.particle_filter(x, u, n_samples=None, track_paths=True)
    assert exact.exhaustive and exact.log_weights.shape == (64, 1)
    # Path c sets unit j of step t to bit t k + j: the tracked paths decode to 0..63.
    assert torch.equal(exact.path_codes()[:, 0], torch.arange(64))
    assert torch.exp(exact.log_weights).sum().item() == pytest.approx(1.0, abs=1e-12)
    with torch.no_grad():
        log_prior, log_lik = brute_force(net, x, u)
    assert torch.exp(log_prior).sum().item() == pytest.approx(1.0, abs=1e-12)
    marginal = torch.logsumexp(log_prior + log_lik, dim=0).item()
    assert exact.log_likelihood.item() == pytest.approx(marginal, rel=1e-10)
    torch.testing.assert_close(
        exact.log_weights[:, 0], log_prior + log_lik - marginal, rtol=1e-9, atol=1e-9
    )


@pytest.mark.parametrize("resample", ["never", "always", 0.5])
def test_smc_likelihood_is_unbiased_and_converges_to_the_exact_value(resample):
    net, x, u = tiny_problem()
    exact = net.log_likelihood(x, u, n_samples=None).item()
    repeats = 400  # independent estimates, as rows of one batch
    xs, us = x.expand(repeats, -1, -1), u.expand(repeats, -1, -1)
    biases, spreads = [], []
    for m in (4, 32, 1024):
        g = torch.Generator().manual_seed(m)
        estimates = net.log_likelihood(xs, us, n_samples=m, resample=resample, generator=g)
        ratio = torch.exp(estimates - exact)
        # E[p_hat] = p: the mean ratio is 1 within 4 standard errors.
        assert abs(ratio.mean().item() - 1.0) < 4 * ratio.std().item() / math.sqrt(repeats) + 1e-3
        biases.append(exact - estimates.mean().item())
        spreads.append(estimates.std().item())
    # Jensen: log p_hat is biased low; bias and spread shrink as M grows.
    assert biases[0] > biases[1] > abs(biases[2]) - 0.01 and abs(biases[2]) < 0.02
    assert spreads[0] > 2 * spreads[1] > 4 * spreads[2]


@pytest.mark.parametrize("resample", ["never", "always", 0.5])
def test_final_weights_match_the_exact_path_posterior(resample):
    net, x, u = tiny_problem(seed=1)
    exact = net.particle_filter(x, u, n_samples=None)
    posterior = torch.exp(exact.log_weights[:, 0])
    repeats, m = 40, 2000
    g = torch.Generator().manual_seed(0)
    result = net.particle_filter(
        x.expand(repeats, -1, -1), u.expand(repeats, -1, -1), n_samples=m,
        resample=resample, generator=g, track_paths=True,
    )
    weights = torch.exp(result.log_weights)  # (M, repeats)
    estimate = torch.zeros(64, dtype=torch.float64).index_add_(
        0, result.path_codes().flatten(), weights.flatten()
    ) / repeats
    total_variation = 0.5 * (estimate - posterior).abs().sum().item()
    assert total_variation < 0.03
    # The posterior is far from the prior, so matching it is not trivial.
    with torch.no_grad():
        prior = torch.exp(brute_force(net, x, u)[0])
    assert 0.5 * (prior - posterior).abs().sum().item() > 0.5
    if resample == "never":
        assert int(result.n_resampled.sum()) == 0
    elif resample == "always":
        assert torch.equal(result.n_resampled, torch.full((repeats,), 2))


def test_carried_windows_give_the_same_estimator_as_one_pass():
    net, x, u = tiny_problem(steps=4)
    exact = net.log_likelihood(x, u, n_samples=None).item()
    repeats, m = 400, 256
    xs, us = x.expand(repeats, -1, -1), u.expand(repeats, -1, -1)

    g = torch.Generator().manual_seed(0)
    mask = torch.ones(repeats, 4, dtype=torch.bool)
    first = particle_filter(net, xs[:, :2], us[:, :2], None, mask[:, :2], m, 0.5, g)
    second = particle_filter(net, xs[:, 2:], us[:, 2:], None, mask[:, 2:], m, 0.5, g,
                             carry=first.carry)
    ratio = torch.exp(second.log_likelihood - exact)
    assert abs(ratio.mean().item() - 1.0) < 4 * ratio.std().item() / math.sqrt(repeats)
    assert abs(second.log_likelihood.mean().item() - exact) < 0.05


def test_without_recurrence_the_network_is_the_feed_forward_snn():
    torch.manual_seed(2)
    snn = SNN(3, 2, (5, 4), (1, 2), activation="tanh", output_std="learned").double()
    x = torch.randn(4, 3, 3, dtype=torch.float64)
    u = torch.randn(4, 3, 2, dtype=torch.float64)
    a = torch.randn(4, 3, 2, 2, dtype=torch.float64)
    full = a @ a.transpose(-1, -2) + torch.eye(2, dtype=torch.float64)
    diagonal = torch.rand(4, 3, 2, dtype=torch.float64) + 0.5
    for net in (RecurrentSNN.from_snn(snn, recurrent=False), RecurrentSNN.from_snn(snn)):
        assert net.recurrent == bool(len(net.recurrent_layers))
        for precisions in (None, full, diagonal):
            flat = None if precisions is None else precisions.reshape(12, *precisions.shape[2:])
            per_step = snn.log_likelihood(
                x.reshape(12, 3), u.reshape(12, 2), n_samples=None, target_precisions=flat
            )
            sequence = net.log_likelihood(x, u, n_samples=None, target_precisions=precisions)
            torch.testing.assert_close(sequence, per_step.reshape(4, 3).sum(1), rtol=1e-12,
                                       atol=1e-12)
    # The feed-forward network has exactly the SNN's parameters.
    plain = RecurrentSNN(3, 2, (5, 4), (1, 2), recurrent=False)
    feed_forward = SNN(3, 2, (5, 4), (1, 2), output_std="learned")
    assert plain.state_dict().keys() == feed_forward.state_dict().keys()


def test_recurrence_changes_the_distribution():
    net, x, u = tiny_problem()
    plain = RecurrentSNN(2, 1, (3, 3), (1, 1), activation="tanh", output_std=0.3,
                         recurrent=False).double()
    plain.load_state_dict(net.state_dict(), strict=False)
    assert abs(plain.log_likelihood(x, u, n_samples=None) - net.log_likelihood(
        x, u, n_samples=None)).item() > 0.1


def test_padded_sequences_match_their_unpadded_likelihood():
    net, x, u = tiny_problem(steps=4)
    short = net.log_likelihood(x[:, :2], u[:, :2], n_samples=None)
    padded_x = torch.cat([x, x])
    padded_u = torch.cat([u, u])
    padded_u[1, 2:] = 1e3  # beyond its length: ignored
    both = net.log_likelihood(padded_x, padded_u, n_samples=None, lengths=[4, 2])
    full = net.log_likelihood(x, u, n_samples=None)
    torch.testing.assert_close(both, torch.cat([full, short]), rtol=1e-12, atol=1e-12)
    precisions = torch.zeros(2, 4, 1, 1, dtype=torch.float64)  # not PD where padded: ignored
    precisions[0], precisions[1, :2] = 1 / 0.09, 1 / 0.09
    with_precisions = net.log_likelihood(
        padded_x, padded_u, n_samples=None, lengths=[4, 2], target_precisions=precisions
    )
    # (the model's std 0.3 is stored as a float32 log: agreement to ~1e-8)
    torch.testing.assert_close(with_precisions, both, rtol=1e-6, atol=1e-6)
    g = torch.Generator().manual_seed(0)
    sampled = net.log_likelihood(padded_x, padded_u, n_samples=4000, lengths=[4, 2], generator=g)
    assert (sampled - both).abs().max().item() < 0.05


def test_persistence_shifts_each_bernoulli_unit_towards_its_previous_value():
    torch.manual_seed(3)
    snn = SNN(3, 2, (5, 4), (1, 2), activation="tanh", output_std="learned").double()
    net = RecurrentSNN.from_snn(snn, persistence=1.5)
    x = torch.randn(6, 3, dtype=torch.float64)
    with torch.no_grad():
        hidden = snn.layers[0].linear(x).tanh()  # layer 2's input, deterministic units as SNN
        logits = [snn.layers[0].linear(x)[:, 0]]
        ones = torch.ones(6, 1, dtype=torch.float64)
        for previous, shift in ((0.5, 0.0), (1.0, 1.5), (0.0, -1.5)):
            state = net.initial_state(6)[None]
            state[..., net._stochastic_index] = previous
            # Evaluate p(h = 1) of every Bernoulli unit (layer 1: unit 0; layer 2: units 0, 1).
            _, _, log_prior = net.transition(net.project_inputs(x), state,
                                             values=torch.ones(1, 6, 3, dtype=torch.float64))
            hidden_on = torch.cat([ones, hidden[:, 1:]], dim=1)  # layer-1 unit 0 set to 1
            layer2 = snn.layers[1].linear(hidden_on)[:, :2]
            expected = (torch.nn.functional.logsigmoid(logits[0] + shift)
                        + torch.nn.functional.logsigmoid(layer2 + shift).sum(1))
            torch.testing.assert_close(log_prior[0], expected, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="persistence"):
        RecurrentSNN.from_snn(snn, recurrent=False, persistence=1.0)


def test_step_carries_the_sampled_stochastic_states():
    torch.manual_seed(0)
    net = RecurrentSNN(1, 1, (4,), (1,))
    with torch.no_grad():  # a sticky unit: fires next step iff it fired now
        net.recurrent_layers[0].weight.zero_()
        net.recurrent_layers[0].weight[0, 0] = 40.0
        net.layers[0].linear.weight.zero_()
        net.layers[0].linear.bias[0] = -20.0
    g = torch.Generator().manual_seed(0)
    x = torch.zeros(200, 1)
    state = net.initial_state(200)
    state[0::2, 0], state[1::2, 0] = 0.0, 1.0  # half the rows: unit off, half on
    first = net.stochastic_states(state)[:, 0].clone()
    for _ in range(10):
        state = net.step(x, state, generator=g).state
        assert torch.equal(net.stochastic_states(state)[:, 0], first)
    deterministic = net.step(x, state, deterministic=True)
    assert torch.equal(net.stochastic_states(deterministic.state)[:, 0], first)


def test_systematic_resampling_copies_each_particle_floor_or_ceil_times():
    g = torch.Generator().manual_seed(0)
    log_weights = torch.log_softmax(torch.randn(10, 50, generator=g, dtype=torch.float64), dim=0)
    ancestors = systematic_resample(log_weights, torch.rand(50, generator=g, dtype=torch.float64))
    counts = torch.zeros(10, 50, dtype=torch.float64).scatter_add_(
        0, ancestors, torch.ones(10, 50, dtype=torch.float64)
    )
    expected = 10 * torch.exp(log_weights)
    assert bool(((counts >= expected.floor()) & (counts <= expected.ceil())).all())


def test_resample_options():
    assert resample_threshold("never") == 0.0
    assert math.isinf(resample_threshold("always"))
    assert resample_threshold(0.5) == 0.5
    for bad in ("sometimes", 0.0, 1.5, True):
        with pytest.raises(ValueError, match="resample"):
            resample_threshold(bad)


def test_exact_enumeration_beyond_the_limit_is_refused():
    net = RecurrentSNN(2, 1, (4,), (2,))
    x, u = torch.zeros(1, 9, 2), torch.zeros(1, 9, 1)
    with pytest.raises(ValueError, match=r"2\^18 paths, above the limit 2\^16"):
        net.log_likelihood(x, u, n_samples=None)
    assert net.log_likelihood(x[:, :8], u[:, :8], n_samples=None).shape == (1,)
    small = RecurrentSNN(2, 1, (4,), (2,), max_enumeration_bits=4)
    with pytest.raises(ValueError, match="max_enumeration_bits"):
        small.log_likelihood(x[:, :3], u[:, :3], n_samples=None)


def test_bad_inputs_get_clear_errors():
    net = RecurrentSNN(2, 1, (4,), (1,))
    x, u = torch.zeros(3, 5, 2), torch.zeros(3, 5, 1)
    with pytest.raises(ValueError, match=r"inputs must have shape \(B, T, 2\)"):
        net.log_likelihood(torch.zeros(3, 2), u)
    with pytest.raises(ValueError, match=r"targets has \(batch, time\) = \(3, 4\)"):
        net.log_likelihood(x, torch.zeros(3, 4, 1))
    bad = x.clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"inputs contains NaN .* row 1"):
        net.log_likelihood(bad, u)
    with pytest.raises(ValueError, match="lengths must lie in"):
        net.log_likelihood(x, u, lengths=[5, 0, 3])
    with pytest.raises(ValueError, match="resample"):
        net.log_likelihood(x, u, resample="sometimes")
    with pytest.raises(ValueError, match="n_samples"):
        net.log_likelihood(x, u, n_samples=0)
    with pytest.raises(ValueError, match="not positive definite"):
        net.log_likelihood(x, u, target_precisions=-np.ones((3, 5, 1, 1)))
    with pytest.raises(ValueError, match=r"state must have shape \(N, 4\), got \(3, 5\)"):
        net.step(x[:, 0], torch.zeros(3, 5))
    with pytest.raises(ValueError, match=r"uniforms must lie in \[0, 1\)"):
        net.step(x[:, 0], uniforms=torch.full((3, 1), 1.0))
    with pytest.raises(ValueError, match="equal length"):
        RecurrentSNN(2, 1, (4, 3), (1,))


def test_a_default_snn_is_refused_as_a_warm_start_with_the_fix():
    """The SNN's default layout predicts a std per configuration, which the recurrent SNN
    has not: the copy is refused, saying what to build instead (before: the RSNN
    constructor's own message, with no word of the warm start)."""
    with pytest.raises(ValueError, match="build the SNN with output_std='learned'"):
        RecurrentSNN.from_snn(SNN(3, 2))
    assert RecurrentSNN.from_snn(SNN(3, 2, output_std="learned")).output_std == "learned"
