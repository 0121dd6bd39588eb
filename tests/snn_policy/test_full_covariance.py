"""Full output covariances (``output_covariance="full"``) of the SNN and the MDN, against
torch.distributions' own Gaussians, exact enumeration, a closed-form maximum-likelihood fit and
the sample covariance of many draws."""

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from snn_policy import MDN, SNN, EMTrainer, RecurrentSNN, SNNPolicy
from snn_policy.annealing import factor_variances
from snn_policy.gaussian import covariance_factors, covariance_scale_tril, gaussian_log_prob
from snn_policy.training import mean_covariance

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def randomize(net: torch.nn.Module, seed: int) -> None:
    """Give every parameter, the zero-initialized heads too, random values of order one."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.copy_(0.5 * torch.randn(parameter.shape, generator=generator))


def test_the_factor_is_diag_std_times_a_unit_lower_triangle():
    log_std = torch.tensor([0.1, -0.3, 0.4])
    entries = torch.tensor([0.5, -1.0, 2.0])  # U[1, 0], U[2, 0], U[2, 1]
    unit = torch.tensor([[1.0, 0, 0], [0.5, 1, 0], [-1.0, 2.0, 1]])
    expected = torch.diag(log_std.exp()) @ unit
    torch.testing.assert_close(covariance_scale_tril(log_std, entries), expected)
    diagonal = covariance_scale_tril(log_std, torch.zeros(3))
    torch.testing.assert_close(diagonal, torch.diag(log_std.exp()))
    with pytest.raises(ValueError, match="3 entries below the diagonal, got 2"):
        covariance_scale_tril(log_std, torch.zeros(2))


def test_the_log_density_is_torchs_multivariate_normal():
    generator = torch.Generator().manual_seed(0)
    targets = torch.randn(6, 3, generator=generator)
    means = torch.randn(4, 6, 3, generator=generator)
    tril = covariance_scale_tril(torch.randn(4, 6, 3, generator=generator),
                                 torch.randn(4, 6, 3, generator=generator))
    expected = MultivariateNormal(means, scale_tril=tril).log_prob(targets)
    # float32 triangular solves against torch's own: agreement to round-off of a few nats.
    torch.testing.assert_close(gaussian_log_prob(targets, means, scale_tril=tril), expected,
                               rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("output_std", ["learned", "predicted"])
def test_the_snn_mixture_is_the_enumerated_mixture_of_full_gaussians(output_std):
    torch.manual_seed(0)
    net = SNN(2, 3, (8, 8), (2, 1), output_std=output_std, output_covariance="full")
    randomize(net, 1)
    x, y = torch.randn(5, 2), torch.randn(5, 3)
    comps = net.components(x, None)
    assert comps.scale_tril is not None
    if output_std == "predicted":
        assert comps.scale_tril.shape == (8, 5, 3, 3)
    # Enumerated by hand: each configuration's MultivariateNormal, weighted by its prior.
    tril = torch.broadcast_to(comps.scale_tril, (8, 5, 3, 3))
    by_hand = torch.logsumexp(
        comps.log_prior + MultivariateNormal(comps.means, scale_tril=tril).log_prob(y), dim=0)
    exact = net.log_likelihood(x, y, n_samples=None)
    torch.testing.assert_close(exact, by_hand, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(net.mixture_distribution(x).log_prob(y), exact,
                               rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match=r"full output covariance.*mixture_distribution"):
        net.mixture(x)


def test_a_full_snn_starts_as_the_diagonal_one():
    torch.manual_seed(0)
    full = SNN(1, 2, (8, 8), (3, 0), output_std="predicted", output_covariance="full")
    diagonal = SNN(1, 2, (8, 8), (3, 0), output_std="predicted")
    state = {k: v for k, v in full.state_dict().items() if not k.startswith("tril")}
    diagonal.load_state_dict(state)
    x, y = torch.randn(7, 1), torch.randn(7, 2)
    # The factor's entries and head start at zero: the same density, to float round-off.
    torch.testing.assert_close(full.log_likelihood(x, y, None), diagonal.log_likelihood(x, y, None))


def test_samples_have_the_modelled_covariance():
    net = SNN(1, 2, (4,), (0,), output_covariance="full")
    with torch.no_grad():
        net.output.weight.zero_()
        net.output.bias.copy_(torch.tensor([1.0, -2.0]))
        net.log_std.copy_(torch.log(torch.tensor([0.5, 2.0])))
        net.tril.fill_(0.75)  # correlation 0.75 / sqrt(1 + 0.75^2) = 0.6
    draws = net.sample(torch.zeros(1, 1), 40_000, torch.Generator().manual_seed(0))[:, 0]
    covariance = torch.cov(draws.T)
    expected = torch.tensor([[0.25, 0.6 * 0.5 * 2.5], [0.6 * 0.5 * 2.5, 6.25]])
    # 40,000 draws: the entries' standard errors are below 0.05 (the largest, var 6.25, has
    # 6.25 * sqrt(2 / 40000) = 0.044); 0.15 is more than three of them.
    torch.testing.assert_close(covariance, expected, rtol=0, atol=0.15)
    torch.testing.assert_close(draws.mean(0), torch.tensor([1.0, -2.0]), rtol=0, atol=0.05)


def correlated_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    z, e = rng.standard_normal((2, n))
    y = np.stack([0.3 * z, 0.2 * (0.8 * z + 0.6 * e)], axis=1).astype(np.float32)
    return rng.uniform(-1, 1, (n, 1)).astype(np.float32), y


@pytest.mark.parametrize("model", ["SNN", "MDN"])
def test_em_fits_the_sample_covariance_of_correlated_noise(model):
    x, y = correlated_data(2000, 0)
    torch.manual_seed(0)
    if model == "SNN":
        net: SNN | MDN = SNN(1, 2, (8,), (0,), output_covariance="full")
    else:
        net = MDN(1, 2, (8,), 1, output_std="learned", output_covariance="full")
    EMTrainer(lr=1e-2, batch_size=200, seed=0).fit(net, x, y, epochs=60, progress=False)
    with torch.no_grad():
        comps = net.components(torch.as_tensor(x[:1]), None)
    assert comps.scale_tril is not None
    fitted = (comps.scale_tril @ comps.scale_tril.transpose(-1, -2)).reshape(2, 2)
    sample = torch.cov(torch.as_tensor(y).T)  # the maximum-likelihood covariance, x carries none
    correlation = fitted[0, 1] / fitted.diagonal().prod().sqrt()
    # The true correlation is 0.8, the sample one within 0.01 of it; training to 0.03.
    assert abs(float(correlation) - float(sample[0, 1] / sample.diagonal().prod().sqrt())) < 0.03
    torch.testing.assert_close(fitted.diagonal(), sample.diagonal(), rtol=0.1, atol=0)


def test_the_mdn_mixture_is_its_heads_mixture_of_full_gaussians():
    torch.manual_seed(0)
    net = MDN(1, 2, (8,), 3, output_covariance="full")
    randomize(net, 2)
    x, y = torch.randn(4, 1), torch.randn(4, 2)
    with torch.no_grad():  # the heads read by hand: component k's entries k*d .. k*d + d - 1
        hidden = torch.sigmoid(net.layers[0].linear(x))
        logits, means = net.logits(hidden), net.means(hidden).reshape(4, 3, 2)
        std = net.log_stds(hidden).reshape(4, 3, 2).clamp(-7, 5).exp()
        u = net.trils(hidden).reshape(4, 3)  # one entry below the diagonal per component
        covariance = torch.stack([
            torch.stack([std[..., 0] ** 2, std[..., 0] * std[..., 1] * u], -1),
            torch.stack([std[..., 0] * std[..., 1] * u, std[..., 1] ** 2 * (1 + u**2)], -1),
        ], -2)
    components = MultivariateNormal(means, covariance_matrix=covariance)
    expected = MixtureSameFamily(Categorical(logits=logits), components).log_prob(y)
    torch.testing.assert_close(net.log_likelihood(x, y, None), expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(net.mixture_distribution(x).log_prob(y), expected,
                               rtol=1e-5, atol=1e-5)


def test_diagonal_samples_keep_their_random_numbers():
    """The draws of a diagonal model: the configurations by ``multinomial``, then the noise."""
    torch.manual_seed(0)
    net = MDN(1, 2, (8,), 3)
    randomize(net, 5)
    x = torch.randn(4, 1)
    with torch.no_grad():
        samples = net.sample(x, 6, torch.Generator().manual_seed(7))
        comps = net.components(x)
        generator = torch.Generator().manual_seed(7)
        index = torch.multinomial(comps.log_prior.T.exp(), 6, replacement=True,
                                  generator=generator).T  # (6, 4)
        eps = torch.randn((6, 4, 2), generator=generator)
        rows = torch.arange(4)
        expected = (comps.means[index, rows] + eps * comps.log_std.exp()[index, rows])
    torch.testing.assert_close(samples, expected)


@pytest.mark.parametrize("model", ["SNN", "MDN"])
def test_a_predicted_factor_follows_a_correlation_that_changes_with_x(model):
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (3000, 1)).astype(np.float32)
    z, e = rng.standard_normal((2, 3000))
    sign = np.sign(x[:, 0])  # correlation +0.8 for x > 0, -0.8 for x < 0
    y = 0.3 * np.stack([z, sign * 0.8 * z + 0.6 * e], 1).astype(np.float32)
    torch.manual_seed(0)
    net = (SNN(1, 2, (16,), (0,), activation="tanh", output_std="predicted",
               output_covariance="full") if model == "SNN"
           else MDN(1, 2, (16,), 1, activation="tanh", output_covariance="full"))
    EMTrainer(lr=1e-2, batch_size=200, seed=0).fit(net, x, y, epochs=60, progress=False)
    with torch.no_grad():
        comps = net.components(torch.tensor([[-0.7], [0.7]]), None)
    assert comps.scale_tril is not None
    tril = torch.broadcast_to(comps.scale_tril, (1, 2, 2, 2))[0]
    covariance = tril @ tril.transpose(-1, -2)
    correlation = covariance[:, 0, 1] / covariance.diagonal(dim1=-2, dim2=-1).prod(-1).sqrt()
    # 3,000 points, about 1,000 on each side of |x| > 0.4: the sample correlation is within
    # 0.02 of +-0.8 there; the fitted one, a smooth function of x, to 0.1.
    torch.testing.assert_close(correlation, torch.tensor([-0.8, 0.8]), rtol=0, atol=0.1)


@pytest.mark.parametrize("model", ["SNN", "MDN"])
def test_set_output_std_leaves_a_diagonal_covariance(model):
    torch.manual_seed(0)
    net = (SNN(1, 2, (8,), (2,), output_std="predicted", output_covariance="full")
           if model == "SNN" else MDN(1, 2, (8,), 2, output_covariance="full"))
    randomize(net, 3)
    log_std = torch.tensor([-1.0, 0.5])
    net.set_output_std(log_std)
    comps = net.components(torch.randn(3, 1), None)
    assert comps.scale_tril is not None
    expected = torch.diag(log_std.exp()).expand_as(torch.broadcast_to(
        comps.scale_tril, (*comps.means.shape, 2)))
    torch.testing.assert_close(torch.broadcast_to(comps.scale_tril, expected.shape), expected)


@pytest.mark.parametrize("covariance", ["diagonal", "full"])
def test_a_checkpoint_takes_the_trained_models_output_noise(covariance):
    """What the pipeline does to the SNN's checkpoints after training with precisions."""
    trained, checkpoint = (SNN(1, 3, (8,), (2,), output_std="predicted",
                               output_covariance=covariance) for _ in range(2))
    randomize(trained, 1)
    randomize(checkpoint, 2)  # heads and factor too: they must not survive the copy
    root = torch.tensor([[1.0, 0.0, 0.0], [0.4, 0.6, 0.0], [-0.3, 0.2, 0.5]])
    target = root @ root.T if covariance == "full" else torch.diag(torch.tensor([0.2, 1.5, 0.7]))
    trained.set_output_covariance(target)
    checkpoint.copy_output_noise(trained)
    inputs = torch.randn(5, 1)
    ours, theirs = checkpoint.components(inputs, None), trained.components(inputs, None)
    assert torch.equal(torch.broadcast_to(ours.log_std, ours.means.shape),
                       torch.broadcast_to(theirs.log_std, theirs.means.shape))
    if covariance == "full":
        assert ours.scale_tril is not None and theirs.scale_tril is not None
        assert torch.equal(ours.scale_tril, theirs.scale_tril)
        factor = ours.scale_tril.reshape(-1, 3, 3)[0]
    else:
        factor = torch.diag(ours.log_std.reshape(-1, 3)[0].exp())
    # float32 Cholesky factor and its product: a few ulps of entries of order one.
    torch.testing.assert_close(factor @ factor.T, target, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="output_covariance"):
        SNN(1, 3, (8,), (2,), output_covariance="diagonal").copy_output_noise(
            SNN(1, 3, (8,), (2,), output_covariance="full"))


def test_a_full_snn_policy_saves_loads_and_samples_its_mixture(tmp_path):
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    policy = SNNPolicy(spaces.Box(-1.0, 1.0, (3,), np.float32), box, lambda _: 1e-3,
                       hidden_sizes=(8, 8), stochastic_sizes=(2, 0), output_std="predicted",
                       output_covariance="full")
    randomize(policy.snn, 4)
    obs = torch.randn(5, 3)
    distribution = policy.get_distribution(obs)
    actions = torch.randn(5, 2)
    latent = policy.mlp_extractor.forward_actor(policy.extract_features(obs))
    torch.testing.assert_close(distribution.log_prob(actions),
                               policy.snn.log_likelihood(latent, actions, None))
    policy.save(tmp_path / "policy.zip")
    loaded = SNNPolicy.load(tmp_path / "policy.zip")
    assert loaded.snn.output_covariance == "full"
    torch.testing.assert_close(loaded.get_distribution(obs).log_prob(actions),
                               distribution.log_prob(actions))
    one = latent[:1].detach()
    torch.manual_seed(0)  # the policy samples from torch's global generator
    with torch.no_grad():
        draws = policy.get_distribution(obs[:1].expand(40_000, 3)).sample()
        comps = policy.snn.components(one, None)
    weights = comps.log_prior[:, 0].exp()  # (4,)
    means = comps.means[:, 0]
    tril = torch.broadcast_to(comps.scale_tril, (4, 1, 2, 2))[:, 0]
    second = tril @ tril.transpose(-1, -2) + means[:, :, None] * means[:, None, :]
    mean = (weights[:, None] * means).sum(0)
    covariance = (weights[:, None, None] * second).sum(0) - mean[:, None] * mean[None, :]
    # 40,000 draws: entry (i, j)'s standard error is at most sqrt(2 v_i v_j / 40000) for a
    # Gaussian (v the variances; the modes, close together here, change it little), a mean's
    # sqrt(v_i / 40000); each is checked to 6 of them.
    variances = covariance.diagonal()
    bound = 6 * torch.sqrt(2 * variances[:, None] * variances[None, :] / 40_000)
    assert bool(((torch.cov(draws.T) - covariance).abs() <= bound).all())
    assert bool(((draws.mean(0) - mean).abs() <= 6 * torch.sqrt(variances / 40_000)).all())


def test_bad_covariance_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="output_covariance must be 'diagonal' or 'full'"):
        SNN(1, 2, (4,), (1,), output_covariance="dense")
    with pytest.raises(ValueError, match=r"needs output_std 'learned' or 'predicted', got 0\.3"):
        SNN(1, 2, (4,), (1,), output_std=0.3, output_covariance="full")
    with pytest.raises(ValueError, match="needs output_std"):
        MDN(1, 2, (4,), 2, output_std=0.3, output_covariance="full")
    with pytest.raises(ValueError, match="RecurrentSNN has a diagonal output covariance"):
        RecurrentSNN.from_snn(SNN(1, 2, (4,), (1,), output_std="learned",
                                  output_covariance="full"))


def test_a_one_dimensional_full_covariance_is_the_diagonal_one():
    torch.manual_seed(0)
    full = SNN(1, 1, (6,), (2,), output_std="predicted", output_covariance="full")
    assert full.tril is not None and full.tril.numel() == 0
    x, y = torch.randn(4, 1), torch.randn(4, 1)
    comps = full.components(x, None)
    std = torch.exp(torch.broadcast_to(comps.log_std, comps.means.shape))
    by_hand = torch.logsumexp(comps.log_prior - 0.5 * ((y - comps.means) / std).square().sum(-1)
                              - torch.log(std).sum(-1) - 0.5 * math.log(2 * math.pi), dim=0)
    torch.testing.assert_close(full.log_likelihood(x, y, None), by_hand)


def ring_draw(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The ring probe's data: y on the unit circle plus N(0, 0.05^2) noise, x uninformative."""
    angle = rng.uniform(0, 2 * np.pi, n)
    y = np.stack([np.cos(angle), np.sin(angle)], 1) + 0.05 * rng.standard_normal((n, 2))
    return rng.uniform(-1, 1, (n, 1)).astype(np.float32), y.astype(np.float32)


def test_on_the_ring_a_full_covariance_keeps_the_samples_on_the_circle():
    """The ring probe (``benchmarks/em_modes.py``), fast: 1,000 points and 100 epochs."""
    x, y = ring_draw(1000, np.random.default_rng(0))
    xt, yt = ring_draw(2000, np.random.default_rng(100))
    results = {}
    for covariance in ("full", "diagonal"):
        torch.manual_seed(0)
        net = SNN(1, 2, (32, 32), (3, 0), activation="tanh", output_std="predicted",
                  output_covariance=covariance)
        trainer = EMTrainer(lr=3e-3, batch_size=100, seed=0)
        trainer.fit(net, x, y, epochs=100, progress=False)
        with torch.no_grad():
            samples = net.sample(torch.as_tensor(xt), 1, torch.Generator().manual_seed(0))[0]
        off = float((samples.norm(dim=1) - 1).abs().gt(0.2).float().mean())  # 4 noise stds
        results[covariance] = trainer.evaluate(net, xt, yt), off
    (full_nats, full_off), (diagonal_nats, diagonal_off) = results["full"], results["diagonal"]
    # Measured on seeds 0-2: full 2.0-5.1% off the circle, diagonal 11.5-13.8% (a std per axis
    # cannot stretch along the ring between the axes); full -0.54 to -0.65 nats, diagonal
    # -0.86 to -0.89. The bounds sit between the two sets.
    assert full_off < 0.08
    assert diagonal_off > 0.09
    assert full_nats > diagonal_nats + 0.1


@pytest.mark.parametrize("dim", [1, 3, 5])
def test_the_factors_of_a_covariance_rebuild_its_cholesky_factor(dim):
    half = torch.randn(dim, dim, generator=torch.Generator().manual_seed(dim), dtype=torch.float64)
    covariance = half @ half.T + 0.1 * torch.eye(dim, dtype=torch.float64)
    log_std, entries = covariance_factors(covariance)
    tril = covariance_scale_tril(log_std, entries)
    torch.testing.assert_close(tril, torch.linalg.cholesky(covariance))
    torch.testing.assert_close(tril @ tril.T, covariance)


@pytest.mark.parametrize("full", [True, False])
def test_the_mean_covariance_has_the_variances_mean_as_its_diagonal(full):
    """Bit for bit: a diagonal model's std after training with precisions is 0.5 log of it."""
    generator = torch.Generator().manual_seed(0)
    half = torch.randn(20_000, 3, 3, generator=generator)
    factor = (torch.linalg.cholesky(half @ half.transpose(1, 2) + torch.eye(3)) if full
              else torch.rand(20_000, 3, generator=generator) + 0.1)
    covariance = mean_covariance(factor)
    assert torch.equal(torch.diagonal(covariance), factor_variances(factor, full).mean(dim=0))
    if full:
        torch.testing.assert_close(covariance, torch.cholesky_inverse(factor).mean(dim=0))


@pytest.mark.parametrize("model", ["SNN", "SNN learned", "MDN", "MDN learned"])
def test_after_training_with_precisions_a_full_model_has_their_mean_covariance(model):
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (400, 1)).astype(np.float32)
    y = np.where(rng.random((400, 1)) < 0.5, 0.5, -0.5) * np.array([[1.0, 0.6]])
    y = (y + 0.05 * rng.standard_normal((400, 2))).astype(np.float32)
    half = rng.normal(size=(400, 2, 2))
    precisions = (half @ half.transpose(0, 2, 1) + 0.5 * np.eye(2)) * 400.0  # correlated
    torch.manual_seed(0)
    std = "learned" if model.endswith("learned") else "predicted"
    net = (SNN(1, 2, (8,), (1,), output_std=std, output_covariance="full")
           if model.startswith("SNN") else MDN(1, 2, (8,), 2, output_std=std,
                                               output_covariance="full"))
    history = EMTrainer(lr=1e-2, batch_size=100, seed=0).fit(
        net, x, y, target_precisions=precisions, epochs=6, progress=False)
    with torch.no_grad():
        comps = net.components(torch.as_tensor(x[:3]), None)
    assert comps.scale_tril is not None
    tril = torch.broadcast_to(comps.scale_tril, (*comps.means.shape, 2))
    covariance = (tril @ tril.transpose(-1, -2)).double()
    # The precisions as the trainer used them after the annealing (scaled by its fit), inverted
    # in float64; the model's factor is float32 (relative round-off near 1e-6).
    expected = np.linalg.inv(precisions * history.precision_scale).mean(axis=0)
    torch.testing.assert_close(covariance, torch.as_tensor(expected).expand_as(covariance),
                               rtol=1e-4, atol=1e-9)
