"""The SNN's predicted std (``output_std="predicted"``) and the unit-scale fan-out of its
Bernoulli units (`HybridNetwork.initialize_bernoulli_fan_out`), against
analytic truths: heteroscedastic noise of known std, modes of known widths, and the additive
structure of a nearly linear layer."""

import math

import numpy as np
import pytest
import torch

from snn_policy import SNN, EMTrainer, RecurrentSNN, SNNPolicy
from snn_policy.network import BERNOULLI_FAN_OUT_STD

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def additive_residual(net: SNN) -> float:
    """How far the second hidden layer is from additive in the first layer's Bernoulli units.

    The layer's outputs for the 2^k configurations (at x = 0) are fitted by least squares with
    ``a + B h``; the result is the residual's norm relative to the outputs' spread (0: exactly
    additive, as a linear layer would be).
    """
    configurations = net.configurations()[:, None, :]
    with torch.no_grad():
        first = net.layers[0](torch.zeros(1, net.input_dim), values=configurations)[0]
        second = net.layers[1](first)[0][:, 0, :]
    design = torch.cat([torch.ones(len(configurations), 1), configurations[:, 0, :]], dim=1)
    residual = second - design @ torch.linalg.lstsq(design, second).solution
    return float(residual.norm() / (second - second.mean(dim=0)).norm())


@pytest.mark.parametrize("seed", range(3))
def test_the_fan_out_of_bernoulli_units_makes_the_next_layer_non_additive(seed):
    torch.manual_seed(seed)
    net = SNN(1, 2, (16, 16), (3, 0), activation="sigmoid", output_std="learned")
    # PyTorch's default weights (+-1/4 here) keep the sigmoid layer nearly linear: measured
    # residuals 0.007-0.014 over seeds 0-4, so 0.03 leaves a factor 2 of room.
    assert additive_residual(net) < 0.03
    deterministic_before = net.layers[1].linear.weight[:, 3:].clone()
    net.initialize_bernoulli_fan_out(torch.Generator().manual_seed(seed))
    # Measured 0.11-0.16 over seeds 0-4: ten times the default's departure from additivity.
    assert additive_residual(net) > 0.08
    fan_out = net.layers[1].linear.weight[:, :3]
    # 48 draws of N(0, 1): the sample std's standard error is about 0.1, so +-0.4 is 4 of them.
    assert abs(float(fan_out.detach().std()) - BERNOULLI_FAN_OUT_STD) < 0.4
    assert torch.equal(net.layers[1].linear.weight[:, 3:], deterministic_before)


def test_bernoulli_units_in_the_last_layer_leave_the_hidden_weights_alone():
    torch.manual_seed(0)
    net = SNN(1, 2, (8, 8), (0, 2))
    before = [layer.linear.weight.clone() for layer in net.hidden_layers]
    net.initialize_bernoulli_fan_out(torch.Generator().manual_seed(0))
    assert all(torch.equal(b, layer.linear.weight)
               for b, layer in zip(before, net.hidden_layers, strict=True))


def fan_out_weights_after_fit(fan_out_std: float | None, init_output: bool = True
                              ) -> tuple[torch.Tensor, torch.Tensor]:
    """The weights from 4 first-layer Bernoulli units into a 64-unit second layer, before and
    after one epoch of EM at a tiny rate (1e-7: 2 Adam steps move a weight by at most 2e-7)."""
    torch.manual_seed(0)
    net = SNN(1, 1, (8, 64), (4, 0))
    before = net.layers[1].linear.weight[:, :4].detach().clone()
    x = torch.linspace(-1, 1, 200)[:, None]
    y = torch.where(torch.arange(200)[:, None] % 2 == 0, 0.5, -0.5)
    options = {} if fan_out_std == "default" else {"fan_out_std": fan_out_std}
    EMTrainer(lr=1e-7, seed=0, init_output=init_output, **options).fit(net, x, y, epochs=1,
                                                                       progress=False)
    return before, net.layers[1].linear.weight[:, :4].detach()


@pytest.mark.parametrize("fan_out_std", ["default", 2.5])
def test_the_trainer_draws_the_fan_out_before_training(fan_out_std):
    before, after = fan_out_weights_after_fit(fan_out_std)
    std = BERNOULLI_FAN_OUT_STD if fan_out_std == "default" else fan_out_std
    # 256 draws of N(0, std^2): their sample std is within 25% of std (5.6 of its own
    # relative standard errors, 1/sqrt(512)); PyTorch's init has std 1/sqrt(3 * 8) = 0.2.
    assert abs(float(after.std()) / std - 1) < 0.25
    assert float((after - before).abs().max()) > 0.1


@pytest.mark.parametrize("options", [dict(fan_out_std=None), dict(fan_out_std=1.0,
                                                                      init_output=False)],
                         ids=["none", "no init_output"])
def test_without_the_fan_out_the_weights_keep_their_initialization(options):
    before, after = fan_out_weights_after_fit(**options)
    assert float((after - before).abs().max()) < 1e-5  # 2 steps of at most 1e-7 each


def test_the_output_start_leaves_the_fan_out_alone_and_a_bad_std_is_refused():
    torch.manual_seed(0)
    net = SNN(1, 1, (8, 8), (2, 0))
    before = net.layers[1].linear.weight.clone()
    with torch.no_grad():
        net.initialize_output(torch.zeros(1), torch.ones(1), torch.Generator().manual_seed(0))
    assert torch.equal(net.layers[1].linear.weight, before)
    for std in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="fan-out std must be a finite number > 0"):
            net.initialize_bernoulli_fan_out(torch.Generator(), std=std)
        with pytest.raises(ValueError, match="fan_out_std must be a finite number > 0 or None"):
            EMTrainer(fan_out_std=std)


def test_a_predicted_std_starts_as_the_learned_one():
    torch.manual_seed(0)
    predicted = SNN(2, 2, (6, 5), (1, 2), output_std="predicted", log_std_init=-1.0)
    learned = SNN(2, 2, (6, 5), (1, 2), output_std="learned", log_std_init=-1.0)
    learned.load_state_dict(predicted.state_dict(), strict=False)  # all but the zero head
    x, y = torch.randn(7, 2), torch.randn(7, 2)
    assert torch.allclose(predicted.log_likelihood(x, y, n_samples=None),
                          learned.log_likelihood(x, y, n_samples=None), atol=1e-6)


def test_a_predicted_std_follows_heteroscedastic_noise():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (3000, 1)).astype(np.float32)
    true_std = 0.05 + 0.45 * (x[:, 0] + 1) / 2  # 0.05 at x = -1 to 0.5 at x = 1
    y = (true_std * rng.standard_normal(3000))[:, None].astype(np.float32)
    torch.manual_seed(0)
    net = SNN(1, 1, (16,), (0,), output_std="predicted")
    trainer = EMTrainer(seed=0)
    trainer.fit(net, x, y, epochs=60, progress=False, normalize_inputs=True)
    grid = np.array([[-0.8], [0.0], [0.8]], dtype=np.float32)
    std = net.mixture(torch.as_tensor(grid))[2][:, 0, 0].detach().numpy()
    truth = 0.05 + 0.45 * (grid[:, 0] + 1) / 2
    # 1,000 points per third of the range fit a std to a few %; the linear head on 16 sigmoid
    # units bends the std's curve a little, so 20% is the bound.
    np.testing.assert_allclose(std, truth, rtol=0.2)
    # The best shared std, E[std^2]^(1/2), loses 0.5 log E[std^2] - E[log std] nats per point
    # against the truth (0.29 here, computed from the draws); the predicted std recovers most.
    gap = 0.5 * math.log(np.mean(true_std**2)) - np.mean(np.log(true_std))
    learned = SNN(1, 1, (16,), (0,), output_std="learned")
    EMTrainer(seed=0).fit(learned, x, y, epochs=60, progress=False, normalize_inputs=True)
    assert trainer.evaluate(net, x, y) - trainer.evaluate(learned, x, y) > 0.8 * gap


@pytest.mark.parametrize("seed", range(2))
def test_each_configuration_learns_its_own_std(seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.05, 0.05, (2000, 1)).astype(np.float32)
    narrow = rng.random(2000) < 0.5
    y = np.where(narrow, -0.5 + 0.02 * rng.standard_normal(2000),
                 0.5 + 0.2 * rng.standard_normal(2000))[:, None].astype(np.float32)
    torch.manual_seed(seed)
    net = SNN(1, 1, (16, 16), (1, 0), output_std="predicted")
    # The trainer's defaults (its fan-out and cosine decay); 40 epochs, half of them
    # after the annealing at a decaying rate, left the stds at 0.027 and 0.162.
    EMTrainer(seed=seed).fit(net, x, y, epochs=80, progress=False, normalize_inputs=True)
    log_weights, means, std = net.mixture(torch.zeros(1, 1))
    order = torch.argsort(means[0, :, 0])
    # 1,000 points per mode fit each mode's std to about 2% (its standard error); measured
    # 0.019-0.021 and 0.195-0.202 on seeds 0-1, so 20% leaves room for the fitted means.
    np.testing.assert_allclose(std[0, order, 0].detach().numpy(), [0.02, 0.2], rtol=0.2)
    np.testing.assert_allclose(means[0, order, 0].detach().numpy(), [-0.5, 0.5], atol=0.05)
    np.testing.assert_allclose(log_weights[0].exp().detach().numpy(), [0.5, 0.5], atol=0.05)


def test_with_precisions_a_predicted_std_is_set_from_them():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (400, 1)).astype(np.float32)
    y = np.where(rng.random(400) < 0.5, 0.5, -0.5)[:, None].astype(np.float32)
    precisions = np.full((400, 1), 1 / 0.05**2, dtype=np.float32)
    net = SNN(1, 1, (8, 8), (1, 0), output_std="predicted")
    EMTrainer(seed=0).fit(net, x, y, target_precisions=precisions, epochs=10, progress=False)
    # The std is not in the objective with precisions: the head keeps its zero start, and the
    # shared part is set from the targets' covariances (precision scale fitted by EM: x c).
    head = net.log_std_head
    assert head is not None and not head.weight.any() and not head.bias.any()
    assert torch.isfinite(net.log_std).all()


def test_the_policy_and_persistence_carry_a_predicted_std(tmp_path):
    from gymnasium import spaces

    obs_space = spaces.Box(-1, 1, (3,), dtype=np.float32)
    act_space = spaces.Box(-1, 1, (2,), dtype=np.float32)
    policy = SNNPolicy(obs_space, act_space, lambda _: 1e-3, hidden_sizes=(8, 8),
                       stochastic_sizes=(2, 0), output_std="predicted")
    with torch.no_grad():
        policy.snn.log_std_head.bias.fill_(-2.0)
    path = tmp_path / "policy.zip"
    policy.save(path)
    loaded = SNNPolicy.load(path)
    obs = np.zeros((4, 3), dtype=np.float32)
    std = loaded.snn.mixture(torch.as_tensor(obs))[2]
    assert loaded.snn.output_std == "predicted"
    # exp(0 + (-2)): the saved head's bias, not a fresh zero head.
    assert torch.allclose(std, torch.full_like(std, math.exp(-2.0)))
    actions, _ = loaded.predict(obs, deterministic=False)
    assert actions.shape == (4, 2)


def test_the_recurrent_snn_refuses_a_predicted_std():
    with pytest.raises(ValueError, match="RecurrentSNN has no predicted std"):
        RecurrentSNN(2, 1, (4,), (1,), output_std="predicted")


@pytest.mark.parametrize("output_std", ["predicted", "learned", 0.3])
def test_with_precisions_the_mdn_std_is_set_from_them(output_std):
    # Under precisions the MDN's std is not in the objective: after fitting, a predicted or
    # learned std is the targets' std (0.05 over the square root of the precision scale that
    # EM fitted), the same for every input and component; a fixed one is the user's.
    from snn_policy import MDN

    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (400, 1)).astype(np.float32)
    y = np.where(rng.random(400) < 0.5, 0.5, -0.5)[:, None].astype(np.float32)
    precisions = np.full((400, 1), 1 / 0.05**2, dtype=np.float32)
    torch.manual_seed(0)
    net = MDN(1, 1, (8, 8), 3, output_std=output_std)
    history = EMTrainer(seed=0).fit(net, x, y, target_precisions=precisions, epochs=6,
                                    progress=False)
    _, _, std = net.mixture(torch.as_tensor(x))  # (400, 3, 1)
    expected = 0.3 if output_std == 0.3 else 0.05 / math.sqrt(history.precision_scale)
    # float32 arithmetic of exp(0.5 log v): 1e-5 relative.
    np.testing.assert_allclose(std.detach().numpy(), expected, rtol=1e-5)
