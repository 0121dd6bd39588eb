"""SNN / MDN networks against independent truth: a plain-numpy enumeration of the mixture."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from snn_policy import MDN, SNN
from snn_policy.gaussian import gaussian_log_prob, precision_factor

pytestmark = pytest.mark.usefixtures("one_torch_thread")

NUMPY_ACTIVATIONS = {
    "sigmoid": lambda a: 1.0 / (1.0 + np.exp(-a)),
    "tanh": np.tanh,
    "relu": lambda a: np.maximum(a, 0.0),
}


def reference_mixture(net: SNN, x: np.ndarray) -> dict[tuple[int, ...], tuple]:
    """Plain numpy, one configuration and one input at a time: {bits: (log p(h|x), means)}.

    ``bits[j]`` is the state of stochastic unit j (units numbered in layer order).
    """
    layers = [
        (layer.linear.weight.detach().double().numpy(), layer.linear.bias.detach().double().numpy())
        for layer in net.layers
    ]
    w_out = net.output.weight.detach().double().numpy()
    b_out = net.output.bias.detach().double().numpy()
    act = NUMPY_ACTIVATIONS[net.activation]
    table = {}
    for bits in itertools.product((0, 1), repeat=net.n_stochastic):
        log_priors, means = [], []
        for row in x:
            h, log_p, j = row.astype(np.float64), 0.0, 0
            for (w, b), s in zip(layers, net.stochastic_sizes, strict=True):
                a = w @ h + b
                states = np.array(bits[j : j + s], dtype=np.float64)
                j += s
                p = 1.0 / (1.0 + np.exp(-a[:s]))
                log_p += float(np.sum(states * np.log(p) + (1 - states) * np.log(1 - p)))
                h = np.concatenate([states, act(a[s:])])
            log_priors.append(log_p)
            means.append(w_out @ h + b_out)
        table[bits] = (np.array(log_priors), np.array(means))
    return table


def reference_log_likelihood(net: SNN, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    std = np.exp(net.log_std.detach().double().numpy())
    terms = []
    for log_prior, means in reference_mixture(net, x).values():
        log_lik = -0.5 * (((y - means) / std) ** 2).sum(1) - np.log(std).sum()
        terms.append(log_prior + log_lik - 0.5 * y.shape[1] * math.log(2 * math.pi))
    terms = np.array(terms)
    top = terms.max(0)
    return top + np.log(np.exp(terms - top).sum(0))


def bits_of(index: int, k: int) -> tuple[int, ...]:
    return tuple((index >> j) & 1 for j in range(k))


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "relu"])
def test_mixture_matches_independent_enumeration_with_several_stochastic_layers(activation):
    torch.manual_seed(0)
    # Stochastic units in layers 1 and 3, a deterministic layer between them.
    net = SNN(3, 2, (4, 5, 3), (2, 0, 1), activation=activation).double()
    x = np.random.default_rng(0).normal(size=(6, 3))
    log_w, means, std = net.mixture(torch.tensor(x))
    assert log_w.shape == (6, 8) and means.shape == (6, 8, 2) and std.shape == (6, 8, 2)
    reference = reference_mixture(net, x)
    for index in range(8):
        ref_log_prior, ref_means = reference[bits_of(index, 3)]
        np.testing.assert_allclose(log_w[:, index].detach().numpy(), ref_log_prior, atol=1e-10)
        np.testing.assert_allclose(means[:, index].detach().numpy(), ref_means, atol=1e-10)
    np.testing.assert_allclose(torch.logsumexp(log_w, 1).detach().numpy(), 0.0, atol=1e-12)


def test_exact_log_likelihood_matches_independent_enumeration():
    torch.manual_seed(1)
    net = SNN(2, 2, (6, 4), (2, 2), activation="tanh", output_std=0.3).double()
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(10, 2)), rng.normal(size=(10, 2))
    exact = net.log_likelihood(torch.tensor(x), torch.tensor(y), n_samples=None)
    expected = reference_log_likelihood(net, x, y)
    np.testing.assert_allclose(exact.detach().numpy(), expected, atol=1e-9)


def test_importance_weights_match_exact_posterior():
    torch.manual_seed(2)
    net = SNN(1, 1, (3,), (2,), output_std=0.5).double()
    with torch.no_grad():
        net.output.weight.copy_(torch.tensor([[1.0, -2.0, 0.3]]))
    x, y = np.array([[0.4]]), np.array([[0.8]])
    reference = reference_mixture(net, x)
    std = math.exp(net.log_std.item())
    scores = {}
    for bits, (log_prior, means) in reference.items():
        log_lik = -0.5 * ((y[0, 0] - means[0, 0]) / std) ** 2
        scores[bits] = log_prior[0] + log_lik
    top = max(scores.values())
    z = sum(math.exp(v - top) for v in scores.values())
    posterior = {bits: math.exp(v - top) / z for bits, v in scores.items()}

    # Exhaustive E-step: the exact posterior.
    comps = net.components(torch.tensor(x), None)
    weights = comps.posterior_weights(comps.log_likelihoods(torch.tensor(y)))[:, 0]
    for index in range(4):
        assert weights[index].item() == pytest.approx(posterior[bits_of(index, 2)], abs=1e-10)

    # Sampled E-step: self-normalized weights of prior samples, aggregated per configuration.
    generator = torch.Generator().manual_seed(0)
    samples = net.components(torch.tensor(x), 40000, generator)
    weights = samples.posterior_weights(samples.log_likelihoods(torch.tensor(y)))[:, 0]
    distance = (samples.means[:, None, 0, 0] - comps.means[None, :, 0, 0]).abs()
    assert distance.min(1).values.max().item() < 1e-9  # every sample is one configuration
    config = distance.argmin(1)
    for index in range(4):
        mass = weights[config == index].sum().item()
        assert mass == pytest.approx(posterior[bits_of(index, 2)], abs=0.01)


def test_log_likelihood_estimate_converges_to_exact():
    torch.manual_seed(3)
    net = SNN(2, 1, (8, 6), (3, 2), activation="tanh", output_std=0.2)
    with torch.no_grad():
        net.output.weight.mul_(6.0)  # well separated modes: a hard case for few samples
    x, y = torch.randn(40, 2), torch.randn(40, 1)
    exact = net.log_likelihood(x, y, n_samples=None).detach()
    errors = []
    for m in (3, 30, 300, 30000):
        generator = torch.Generator().manual_seed(m)
        estimate = net.log_likelihood(x, y, n_samples=m, generator=generator).detach()
        errors.append((estimate - exact).abs().mean().item())
    assert errors == sorted(errors, reverse=True)
    assert errors[-1] < 0.01
    assert errors[0] > 10 * errors[-1]


def test_sample_follows_the_mixture():
    torch.manual_seed(4)
    net = SNN(1, 1, (4,), (2,), output_std=0.1)
    with torch.no_grad():
        net.output.weight.copy_(torch.tensor([[2.0, -1.0, 0.0, 0.0]]))
    x = torch.tensor([[0.3], [-0.5]])
    log_w, means, std = net.mixture(x)
    draws = net.sample(x, 20000, generator=torch.Generator().manual_seed(0)).detach()
    assert draws.shape == (20000, 2, 1)
    weights = log_w.exp().detach()
    mix_mean = (weights * means[..., 0].detach()).sum(1)
    mix_var = (weights * (means[..., 0].detach() ** 2 + std[..., 0].detach() ** 2)).sum(1)
    mix_var -= mix_mean**2
    np.testing.assert_allclose(draws.mean(0)[:, 0], mix_mean, atol=0.03)
    np.testing.assert_allclose(draws.var(0)[:, 0], mix_var, rtol=0.05)
    # Without output noise: only the configurations' means occur.
    centres = net.sample(x, 500, noise=False)[:, 0, 0].detach()
    assert set(np.round(centres.numpy(), 5)) <= set(np.round(means[0, :, 0].detach().numpy(), 5))


def test_samples_are_reproducible_from_a_generator():
    net = SNN(2, 2, (5,), (3,))
    x = torch.randn(4, 2)
    a = net.sample(x, 7, generator=torch.Generator().manual_seed(5))
    b = net.sample(x, 7, generator=torch.Generator().manual_seed(5))
    c = net.sample(x, 7, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_mode_is_the_mean_of_the_most_probable_configuration():
    torch.manual_seed(5)
    net = SNN(2, 2, (6,), (3,), activation="tanh")
    x = torch.randn(9, 2)
    log_w, means, _ = net.mixture(x)
    best = log_w.argmax(1)
    expected = means[torch.arange(9), best]
    torch.testing.assert_close(net.mode(x), expected)
    torch.testing.assert_close(net(x), expected)
    # Beyond the enumeration limit the layer-wise rule is used; for one stochastic layer it is
    # exact.
    greedy = SNN(2, 2, (6,), (3,), activation="tanh", max_enumeration_bits=2)
    greedy.load_state_dict(net.state_dict())
    torch.testing.assert_close(greedy.mode(x), expected)


def test_deterministic_network_is_a_single_component():
    net = SNN(3, 2, (8, 8), (0, 0), output_std=0.5)
    x, y = torch.randn(5, 3), torch.randn(5, 2)
    comps = net.components(x, 30)
    assert comps.exhaustive and comps.means.shape == (1, 5, 2)
    expected = torch.distributions.Normal(net(x), 0.5).log_prob(y).sum(1)
    torch.testing.assert_close(net.log_likelihood(x, y, n_samples=30), expected)


def test_gaussian_log_prob_with_full_and_diagonal_precisions_matches_scipy():
    rng = np.random.default_rng(6)
    a = rng.normal(size=(4, 3, 3))
    precisions = a @ a.transpose(0, 2, 1) + 0.5 * np.eye(3)
    y, means = rng.normal(size=(4, 3)), rng.normal(size=(2, 4, 3))
    factor = precision_factor(precisions, 4, 3, dtype=torch.float64)
    got = gaussian_log_prob(torch.tensor(y), torch.tensor(means), factor=factor).numpy()
    for s, b in itertools.product(range(2), range(4)):
        cov = np.linalg.inv(precisions[b])
        assert got[s, b] == pytest.approx(multivariate_normal(means[s, b], cov).logpdf(y[b]))
    diag = rng.uniform(0.5, 4.0, size=(4, 3))
    got_diag = gaussian_log_prob(
        torch.tensor(y), torch.tensor(means), factor=precision_factor(diag, 4, 3, torch.float64)
    )
    got_full = gaussian_log_prob(
        torch.tensor(y),
        torch.tensor(means),
        factor=precision_factor(np.stack([np.diag(d) for d in diag]), 4, 3, torch.float64),
    )
    torch.testing.assert_close(got_diag, got_full)


def test_mdn_log_likelihood_and_mixture_match_scipy():
    torch.manual_seed(7)
    mdn = MDN(2, 2, (8,), 3, activation="tanh").double()
    x, y = torch.randn(5, 2, dtype=torch.float64), torch.randn(5, 2, dtype=torch.float64)
    log_w, means, std = (t.detach().numpy() for t in mdn.mixture(x))
    np.testing.assert_allclose(np.exp(log_w).sum(1), 1.0)
    expected = [
        np.log(
            sum(
                np.exp(log_w[b, k])
                * multivariate_normal(means[b, k], np.diag(std[b, k] ** 2)).pdf(y[b].numpy())
                for k in range(3)
            )
        )
        for b in range(5)
    ]
    np.testing.assert_allclose(mdn.log_likelihood(x, y).detach().numpy(), expected, rtol=1e-10)
    assert mdn.sample(x, 4).shape == (4, 5, 2)
    assert mdn.mode(x).shape == (5, 2)


def test_input_normalization_is_applied_and_saved():
    net = SNN(2, 1, (4,), (1,))
    x = torch.tensor([[10.0, -3.0], [12.0, 1.0]])
    # mean (10, 0), std (2, 0): a zero std (constant feature) is left unscaled.
    expected = net.mixture(torch.tensor([[0.0, -3.0], [1.0, 1.0]]))[1]
    net.set_input_normalization([10.0, 0.0], [2.0, 0.0])
    torch.testing.assert_close(net.mixture(x)[1], expected)
    clone = SNN(2, 1, (4,), (1,))
    clone.load_state_dict(net.state_dict())
    torch.testing.assert_close(clone.mixture(x)[1], expected)
    with pytest.raises(ValueError, match=r"normalization mean must have shape \(2,\)"):
        net.set_input_normalization([1.0], [1.0, 1.0])


def test_clear_errors_for_bad_inputs_and_configurations():
    net = SNN(3, 2, (4,), (2,))
    with pytest.raises(ValueError, match=r"inputs must have shape \(N, 3\)"):
        net.log_likelihood(torch.zeros(5, 4), torch.zeros(5, 2))
    with pytest.raises(ValueError, match="targets has 4 rows but 5"):
        net.log_likelihood(torch.zeros(5, 3), torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"targets must have shape \(N, 2\)"):
        net.log_likelihood(torch.zeros(5, 3), torch.zeros(5))
    bad = torch.zeros(5, 3)
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"inputs contains NaN or infinite values.*row 2"):
        net.sample(bad)
    with pytest.raises(ValueError, match="targets contains NaN"):
        net.log_likelihood(torch.zeros(2, 3), torch.tensor([[0.0, float("inf")], [0.0, 0.0]]))
    big = SNN(3, 2, (10, 10), (7, 6))
    with pytest.raises(ValueError, match="13 stochastic units needs 2\\^13 configurations"):
        big.mixture(torch.zeros(1, 3))
    with pytest.raises(ValueError, match="13 stochastic units"):
        big.log_likelihood(torch.zeros(1, 3), torch.zeros(1, 2), n_samples=None)
    assert big.log_likelihood(torch.zeros(1, 3), torch.zeros(1, 2), n_samples=10).shape == (1,)
    with pytest.raises(ValueError, match="unknown activation 'gelu'"):
        SNN(3, 2, (4,), (1,), activation="gelu")
    with pytest.raises(ValueError, match="cannot have 5 stochastic units"):
        SNN(3, 2, (4,), (5,))
    with pytest.raises(ValueError, match="equal length"):
        SNN(3, 2, (4, 4), (1,))
    with pytest.raises(ValueError, match="output_std must be"):
        SNN(3, 2, (4,), (1,), output_std=-1.0)
    with pytest.raises(ValueError, match="output_std must be 'learned', 'predicted' or a float"):
        MDN(3, 2, (4,), 2, output_std="fixed")


def test_clear_errors_for_bad_precisions():
    with pytest.raises(ValueError, match=r"shape \(3, 2, 2\).*or \(3, 2\)"):
        precision_factor(np.ones((3, 3)), 3, 2)
    with pytest.raises(ValueError, match="not positive definite"):
        precision_factor(np.array([[[1.0, 2.0], [2.0, 1.0]]]), 1, 2)
    with pytest.raises(ValueError, match=r"target_precisions\[1\] is not symmetric"):
        precision_factor(np.array([np.eye(2), [[1.0, 0.5], [0.0, 1.0]]]), 2, 2)
    with pytest.raises(ValueError, match="must be > 0, row 0"):
        precision_factor(np.array([[1.0, 0.0]]), 1, 2)
    with pytest.raises(ValueError, match="NaN"):
        precision_factor(np.array([[1.0, np.nan]]), 1, 2)
