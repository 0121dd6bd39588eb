"""`ComponentActor`'s two ways of drawing an SNN's configurations, against exact enumeration."""

import numpy as np
import pytest
import torch

from snn_policy import MDN, SNN
from snnpc.actors import ComponentActor

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def network() -> SNN:
    """An SNN of 2 inputs and 2 Bernoulli units whose 4 configurations have distinct means."""
    torch.manual_seed(0)
    net = SNN(2, 1, (6, 5), (2, 0), output_std=0.1)
    with torch.no_grad():
        net.initialize_bernoulli_fan_out(torch.Generator().manual_seed(0), std=3.0)
    return net


def configuration_frequencies(actor: ComponentActor, net: SNN, x: np.ndarray,
                              episodes: int) -> np.ndarray:
    """How often each configuration's mean is the action at input ``x``, over episodes."""
    with torch.no_grad():
        means = net.mixture(torch.as_tensor(x[None]))[1][0, :, 0].numpy()
    actor.reset(range(episodes))
    actions = actor.act(np.repeat(x[None], episodes, axis=0), np.ones(episodes, bool))[:, 0]
    index = np.abs(actions[:, None] - means[None]).argmin(axis=1)
    assert np.allclose(actions, means[index], atol=1e-5)  # every action is a configuration's
    return np.bincount(index, minlength=len(means)) / episodes


@pytest.mark.parametrize("draws", ["step", "episode"])
def test_both_draw_the_configurations_with_their_probabilities(draws):
    net = network()
    x = np.array([0.3, -0.5], dtype=np.float32)
    with torch.no_grad():
        weights = net.mixture(torch.as_tensor(x[None]))[0][0].exp().numpy()
    frequencies = configuration_frequencies(ComponentActor(mixture=net, seed=3, draws=draws),
                                            net, x, episodes=20_000)
    # 20,000 draws: each frequency's standard error is at most 0.0035, so 0.015 is 4 of them.
    np.testing.assert_allclose(frequencies, weights, atol=0.015)


def test_episode_draws_hold_the_configuration_and_step_draws_do_not():
    net = network()
    x = np.tile(np.array([[0.3, -0.5]], dtype=np.float32), (200, 1))
    actions = {}
    for draws in ("step", "episode"):
        actor = ComponentActor(mixture=net, seed=3, draws=draws)
        actor.reset(range(200))
        actions[draws] = np.stack([actor.act(x, np.ones(200, bool))[:, 0] for _ in range(10)])
    held = actions["episode"]
    assert np.array_equal(held, np.broadcast_to(held[0], held.shape))
    assert len(np.unique(held[0])) > 1  # the episodes differ from each other
    changes = (actions["step"][1:] != actions["step"][:-1]).any(axis=0).mean()
    assert changes > 0.5  # with fresh draws most episodes change configuration


def test_an_episode_switches_a_unit_once_along_a_monotone_path():
    # One input moving along a line: each unit's firing probability is monotone in it (one
    # layer of Bernoulli units, logits linear in x), so a held uniform is crossed at most once.
    torch.manual_seed(1)
    net = SNN(1, 1, (4, 3), (2, 0), output_std=0.1)
    net.initialize_bernoulli_fan_out(torch.Generator().manual_seed(1), std=3.0)
    path = np.linspace(-3, 3, 61, dtype=np.float32)[:, None]
    actor = ComponentActor(mixture=net, seed=0, draws="episode")
    episodes = 300
    actor.reset(range(episodes))
    configurations = net.configurations().numpy()  # (4, 2): row c holds the bits of c
    bits = []
    for x in path:
        actions = actor.act(np.repeat(x[None], episodes, axis=0), np.ones(episodes, bool))
        with torch.no_grad():
            means = net.mixture(torch.as_tensor(x[None]))[1][0, :, 0].numpy()
        index = np.abs(actions[:, :1] - means[None]).argmin(axis=1)
        assert np.allclose(actions[:, 0], means[index], atol=1e-5)
        bits.append(configurations[index])  # (episodes, 2)
    flips = np.abs(np.diff(np.array(bits), axis=0)).sum(axis=0)  # (episodes, 2)
    assert flips.max() <= 1
    assert flips.sum() > 0  # some episodes do cross


def test_bad_draws_are_refused():
    with pytest.raises(ValueError, match="draws must be one of"):
        ComponentActor(mixture=network(), draws="sometimes")
    with pytest.raises(ValueError, match="a MDN has none"):
        ComponentActor(mixture=MDN(2, 1, (4,), 2), draws="episode")
