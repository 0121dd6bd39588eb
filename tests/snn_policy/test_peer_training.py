"""The peers trained as their authors train them: a residual network, an average of the
weights, z-scored targets (D3IL's agents; Chi et al. 2023)."""

import numpy as np
import pytest
import torch

from snn_policy import DiffusionModel, FlowModel, GenerativeTrainer
from snn_policy.generative import ResidualBlock

PEERS = {"diffusion": DiffusionModel, "flow": FlowModel}


@pytest.mark.parametrize("name", list(PEERS))
def test_a_residual_network_has_an_input_layer_a_block_per_two_layers_and_an_output(name):
    torch.manual_seed(0)
    model = PEERS[name](3, 2, hidden_sizes=(8,) * 4, residual=True, time_embedding_dim=4)
    blocks = [m for m in model.net if isinstance(m, ResidualBlock)]
    linears = [m for m in model.net.modules() if isinstance(m, torch.nn.Linear)]
    assert len(blocks) == 2 and len(linears) == 1 + 4 + 1
    assert linears[0].in_features == 2 + 4 + 3 and linears[-1].out_features == 2
    # A block is h + W2 mish(W1 mish(h)), by hand.
    h = torch.randn(5, 8)
    first, second = (m for m in blocks[0].layers if isinstance(m, torch.nn.Linear))
    mish = torch.nn.functional.mish
    expected = h + second(mish(first(mish(h))))
    torch.testing.assert_close(blocks[0](h), expected, rtol=0, atol=0)


def test_a_residual_network_needs_pairs_of_one_width():
    for sizes in ((8, 8, 8), (8, 16), ()):
        with pytest.raises(ValueError, match="even number of hidden layers of one width"):
            DiffusionModel(3, 2, hidden_sizes=sizes, residual=True)


def test_a_residual_model_saves_and_loads_as_itself(tmp_path):
    torch.manual_seed(0)
    model = DiffusionModel(3, 2, hidden_sizes=(8, 8), residual=True)
    model.save(tmp_path / "model.pt")
    loaded = DiffusionModel.load(tmp_path / "model.pt")
    assert loaded.residual and loaded.hidden_sizes == (8, 8)
    x = torch.randn(4, 3)
    draws = [m.sample(x, 2, generator=torch.Generator().manual_seed(1)) for m in (model, loaded)]
    torch.testing.assert_close(draws[0], draws[1], rtol=0, atol=0)


def data(n=64):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((n, 3)).astype(np.float32)
    y = np.where(rng.random((n, 1)) < 0.5, 2.0, -1.0).astype(np.float32) + x[:, :1]
    return x, np.concatenate([y, 3 * y + 1], axis=1)


@pytest.mark.parametrize("name", list(PEERS))
def test_the_average_of_the_weights_is_the_recursion_over_the_steps(name):
    # One step per epoch (a batch holds all the data), so the epoch callback of a run without
    # the average sees every step's weights; the run with it takes the same steps (the same
    # seed) and must end at e_1 = w_1, e_k = d e_(k-1) + (1 - d) w_k.
    x, y = data()
    decay, steps = 0.8, 6

    def fit(ema_decay):
        """The fitted model, and the weights the epoch callback saw after each step."""
        torch.manual_seed(0)
        model = PEERS[name](3, 2, hidden_sizes=(16, 16), residual=True)
        seen = []
        GenerativeTrainer(batch_size=len(x), seed=3, ema_decay=ema_decay).fit(
            model, x, y, epochs=steps, progress=False, callback=lambda epoch, history: seen.append(
                [p.detach().clone() for p in model.parameters()]))
        return model, seen

    _, weights = fit(None)
    averaged, _ = fit(decay)
    ema = weights[0]
    for step in weights[1:]:
        ema = [decay * e + (1 - decay) * w for e, w in zip(ema, step, strict=True)]
    for got, want in zip(averaged.parameters(), ema, strict=True):
        # float32 round-off of two orders of the same sums (torch's lerp against the above)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    assert not all(torch.equal(a, b) for a, b in zip(averaged.parameters(), weights[-1],
                                                     strict=True))


def test_standard_scaling_z_scores_the_targets():
    x, y = data()
    model = FlowModel(3, 2, hidden_sizes=(8,))
    GenerativeTrainer(seed=0, target_scaling="standard").fit(model, x, y, epochs=1,
                                                             progress=False)
    np.testing.assert_allclose(model.target_normalizer.mean.numpy(), y.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(model.target_normalizer.std.numpy(), y.std(axis=0), rtol=1e-5)


@pytest.mark.parametrize(("options", "message"), [
    ({"ema_decay": 1.0}, r"ema_decay must be a number in \(0, 1\)"),
    ({"ema_decay": float("nan")}, "ema_decay"), ({"ema_decay": "0.9"}, "ema_decay"),
    ({"target_scaling": "minmax"}, "target_scaling must be one of"),
])
def test_bad_training_settings_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        GenerativeTrainer(**options)


def test_z_scored_targets_are_sampled_beyond_one_std():
    # Modes at 0 and 3 with weights 0.8 / 0.2: z-scored, the far mode lies 2 stds out. The
    # predicted clean action is clipped to the training targets' bound, not to one std (which
    # would keep every sample below mean + std).
    rng = np.random.default_rng(0)
    x = np.zeros((2000, 1), np.float32)
    y = np.where(rng.random((2000, 1)) < 0.8, 0.0, 3.0).astype(np.float32)
    y += 0.05 * rng.standard_normal(y.shape).astype(np.float32)
    torch.manual_seed(0)
    model = DiffusionModel(1, 1, hidden_sizes=(64, 64))
    GenerativeTrainer(seed=0, batch_size=500, target_scaling="standard").fit(
        model, x, y, epochs=400, progress=False)
    z = np.abs((y - y.mean()) / y.std()).max()
    assert float(model.target_bound) == pytest.approx(z, rel=1e-5)
    samples = model.sample(torch.zeros(1, 1), 400, generator=torch.Generator().manual_seed(1))
    # the far mode's share is 0.2 (about 0.15-0.18 after this short training); clipped to one
    # std it would be 0
    assert float(((samples - 3.0).abs() < 0.3).float().mean()) > 0.1


def test_a_model_saved_before_the_bound_loads_with_the_range_bound(tmp_path):
    model = DiffusionModel(2, 1, hidden_sizes=(8,))
    state = {k: v for k, v in model.state_dict().items() if k != "target_bound"}
    fresh = DiffusionModel(2, 1, hidden_sizes=(8,))
    fresh.target_bound.fill_(5.0)
    fresh.load_state_dict(state)
    assert float(fresh.target_bound) == 1.0
