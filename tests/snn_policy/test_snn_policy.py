"""SNNPolicy with Stable-Baselines3: PPO/A2C, exact PPO ratios, save/load, EM then fine-tuning."""

import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from snn_policy import EMTrainer, SNNDistribution, SNNPolicy

pytestmark = pytest.mark.usefixtures("one_torch_thread")

POLICY_KWARGS = dict(hidden_sizes=(20, 15), stochastic_sizes=(0, 2))


@pytest.fixture
def pendulum():
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    yield env
    env.close()


def make_policy(**kwargs) -> SNNPolicy:
    return SNNPolicy(
        gym.spaces.Box(-1.0, 1.0, (3,), np.float32),
        gym.spaces.Box(-2.0, 2.0, (1,), np.float32),
        lambda _: 3e-4,
        **kwargs,
    )


@pytest.mark.parametrize("algorithm", [PPO, A2C])
def test_ppo_and_a2c_learn_with_snn_policy_on_pendulum(pendulum, algorithm):
    extra = dict(n_steps=64, batch_size=64, n_epochs=2) if algorithm is PPO else dict(n_steps=8)
    model = algorithm(SNNPolicy, pendulum, seed=0, policy_kwargs=POLICY_KWARGS, **extra)
    before = [p.detach().clone() for p in model.policy.snn.parameters()]
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    after = list(model.policy.snn.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    assert all(torch.isfinite(p).all() for p in model.policy.parameters())
    obs = pendulum.reset()
    actions, _ = model.predict(obs, deterministic=False)
    assert actions.shape == (2, 1) and np.all(np.abs(actions) <= 2.0)
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == (1,)


class RatioProbe(BaseCallback):
    """After each rollout, before PPO's update: max |ratio - 1| over the minibatches PPO uses."""

    def __init__(self) -> None:
        super().__init__()
        self.deviations: list[float] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        policy = self.model.policy
        policy.set_training_mode(True)
        with torch.no_grad():
            for batch in self.model.rollout_buffer.get(self.model.batch_size):
                _, log_prob, _ = policy.evaluate_actions(batch.observations, batch.actions)
                ratio = torch.exp(log_prob - batch.old_log_prob)
                self.deviations.append((ratio - 1).abs().max().item())


@pytest.mark.parametrize("max_enumeration_bits", [12, 1])  # exact mixture; CRN estimate
def test_ppo_ratio_is_one_before_an_update(pendulum, max_enumeration_bits):
    kwargs = dict(POLICY_KWARGS, max_enumeration_bits=max_enumeration_bits)
    model = PPO(
        SNNPolicy, pendulum, n_steps=64, batch_size=32, n_epochs=1, seed=0, policy_kwargs=kwargs
    )
    assert model.policy.get_distribution(torch.zeros(1, 3)).exact == (max_enumeration_bits == 12)
    probe = RatioProbe()
    model.learn(total_timesteps=256, callback=probe)
    assert len(probe.deviations) == 8  # 4 rollouts x 2 minibatches, after updates too
    assert max(probe.deviations) < 1e-5


def test_crn_log_prob_estimates_the_exact_log_prob():
    torch.manual_seed(0)
    exact = make_policy(stochastic_sizes=(0, 3))
    estimated = make_policy(stochastic_sizes=(0, 3), max_enumeration_bits=2, log_prob_samples=4000)
    estimated.load_state_dict(exact.state_dict())
    with torch.no_grad():
        exact.snn.output.weight.normal_(0.0, 1.0)
        estimated.snn.output.weight.copy_(exact.snn.output.weight)
    obs = torch.rand(16, 3) * 2 - 1
    actions = torch.randn(16, 1)
    lp_exact = exact.get_distribution(obs).log_prob(actions)
    dist = estimated.get_distribution(obs)
    lp_estimate = dist.log_prob(actions)
    assert not dist.exact
    torch.testing.assert_close(lp_estimate, lp_exact, atol=0.02, rtol=0)
    # Deterministic and independent of the other rows of the batch.
    torch.testing.assert_close(dist.log_prob(actions), lp_estimate, atol=0, rtol=0)
    half = estimated.get_distribution(obs[8:]).log_prob(actions[8:])
    torch.testing.assert_close(half, lp_estimate[8:])


def test_sampling_draws_hidden_units_then_actions_and_mode_is_most_probable_mean():
    torch.manual_seed(1)
    policy = make_policy(output_std=0.05, stochastic_sizes=(0, 2), activation="sigmoid")
    with torch.no_grad():
        policy.snn.output.weight.zero_()
        policy.snn.output.weight[0, :2] = torch.tensor([1.5, -1.0])
    obs = torch.zeros(1, 3)
    dist = policy.get_distribution(obs)
    log_w, means, _ = policy.snn.mixture(obs)
    draws = torch.stack([dist.sample() for _ in range(400)])[:, 0, 0]
    centres = means[0, :, 0].detach()
    nearest = (draws[:, None] - centres[None]).abs().argmin(1)
    frequencies = torch.bincount(nearest, minlength=4).float() / 400
    torch.testing.assert_close(frequencies, log_w[0].exp().detach(), atol=0.08, rtol=0)
    assert dist.mode()[0, 0] == centres[log_w[0].argmax()]
    components = torch.stack([dist.sample_component_means() for _ in range(50)])
    assert set(components.flatten().tolist()) <= set(centres.tolist())
    # Entropy: None for SB3 (no closed form); the bounds bracket a Monte-Carlo estimate.
    assert dist.entropy() is None
    lower, upper = dist.entropy_bounds()
    many = dist.exact_mixture.sample((20000,))
    estimate = -dist.log_prob(many[:, 0]).mean()
    assert lower.item() - 0.02 < estimate.item() < upper.item() + 0.02


def test_constructor_parameters_are_exactly_the_constructor_arguments():
    policy = make_policy()
    arguments = set(inspect.signature(SNNPolicy.__init__).parameters) - {"self"}
    assert set(policy._get_constructor_parameters()) == arguments


def test_snn_policy_save_load_round_trip(tmp_path):
    torch.manual_seed(2)
    policy = make_policy(
        hidden_sizes=(8, 6, 5),
        stochastic_sizes=(1, 0, 2),
        activation="tanh",
        output_std=0.3,
        net_arch=[16],
        log_prob_samples=16,
        crn_seed=3,
        ortho_init=False,
        share_features_extractor=False,
    )
    policy.pi_features_extractor.normalizer.set_statistics([0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    path = tmp_path / "policy.pt"
    policy.save(str(path))
    loaded = SNNPolicy.load(str(path))
    assert loaded.stochastic_sizes == (1, 0, 2) and loaded.snn.output_std == 0.3
    assert loaded.value_net_arch == [16] and not loaded.share_features_extractor
    obs = np.random.default_rng(0).uniform(-1, 1, size=(5, 3)).astype(np.float32)
    for deterministic in (True, False):
        torch.manual_seed(4)
        expected, _ = policy.predict(obs, deterministic=deterministic)
        torch.manual_seed(4)
        got, _ = loaded.predict(obs, deterministic=deterministic)
        np.testing.assert_array_equal(got, expected)
    obs_t = torch.tensor(obs)
    torch.testing.assert_close(loaded.predict_values(obs_t), policy.predict_values(obs_t))


def test_ppo_save_load_round_trip(tmp_path, pendulum):
    model = PPO(SNNPolicy, pendulum, n_steps=32, batch_size=32, seed=0, policy_kwargs=POLICY_KWARGS)
    model.learn(64)
    model.save(tmp_path / "ppo_snn")
    loaded = PPO.load(tmp_path / "ppo_snn", env=pendulum)
    obs = pendulum.reset()
    for deterministic in (True, False):
        torch.manual_seed(5)
        expected, _ = model.predict(obs, deterministic=deterministic)
        torch.manual_seed(5)
        got, _ = loaded.predict(obs, deterministic=deterministic)
        np.testing.assert_array_equal(got, expected)
    loaded.learn(64)  # and it keeps training


def test_em_trained_policy_is_multimodal_and_can_be_fine_tuned_by_ppo(pendulum):
    """The GPS flow: supervised EM on two-mode demonstrations, then PPO on the same object."""
    model = PPO(SNNPolicy, pendulum, n_steps=64, batch_size=64, seed=0, policy_kwargs=dict(
        hidden_sizes=(20, 15), stochastic_sizes=(0, 1), log_std_init=-1.0
    ))
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, size=(600, 3)).astype(np.float32)
    actions = (rng.choice([-1.0, 1.0], size=(600, 1)) + 0.05 * rng.normal(size=(600, 1)))
    precisions = np.full((600, 1, 1), 1 / 0.05**2)
    EMTrainer(lr=2e-2, batch_size=50, seed=0).fit(
        model.policy, obs, actions.astype(np.float32), precisions, epochs=30, progress=False
    )
    torch.manual_seed(0)
    test_obs = np.repeat(obs[:1], 400, axis=0)
    acted, _ = model.predict(test_obs, deterministic=False)
    assert (acted > 0.5).mean() > 0.25 and (acted < -0.5).mean() > 0.25
    mode, _ = model.predict(obs[:1], deterministic=True)
    assert abs(abs(mode[0, 0]) - 1.0) < 0.2
    model.learn(128)


def test_clear_errors_for_unsupported_configurations():
    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    with pytest.raises(ValueError, match="does not support squash_output=True"):
        SNNPolicy(box, gym.spaces.Box(-1, 1, (1,)), lambda _: 1e-3, squash_output=True)
    with pytest.raises(ValueError, match=r"needs a Box action space, got Discrete\(3\)"):
        SNNPolicy(box, gym.spaces.Discrete(3), lambda _: 1e-3)
    with pytest.raises(ValueError, match="net_arch describes the value network only"):
        SNNPolicy(box, gym.spaces.Box(-1, 1, (1,)), lambda _: 1e-3, net_arch=dict(pi=[8]))
    with pytest.raises(ValueError, match="net_arch must list layer sizes"):
        SNNPolicy(box, gym.spaces.Box(-1, 1, (1,)), lambda _: 1e-3, net_arch=[8, dict(vf=[8])])
    with pytest.raises(ValueError, match="unknown activation"):
        SNNPolicy(box, gym.spaces.Box(-1, 1, (1,)), lambda _: 1e-3, activation="elu")
    with pytest.raises(RuntimeError, match="call proba_distribution"):
        SNNDistribution(1).sample()
