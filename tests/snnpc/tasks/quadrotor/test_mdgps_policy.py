"""On-policy MDGPS on the quadrotor: the MLP as a one-component mixture (against SB3's own
distribution), and the policy sampler against the env itself: its samples are the env's
episodes, a crashed vehicle stays where it crashed, each sample goes to the controller of its
condition and side, and the draws are the same here, on a worker process and when replayed."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import ConstantSchedule

import gps
from snn_policy import MDN
from snnpc.tasks import quadrotor
from snnpc.workers import process_pool

ENV_ID, ENV_KWARGS = "QuadrotorObstacle-v0", {"action_mode": "velocity"}
HORIZON = 75  # steps: the cylinder (3.5 m ahead) is reached at 2 m/s after about 50-65


def test_an_mlp_is_a_mixture_of_its_one_gaussian():
    torch.manual_seed(0)
    policy = ActorCriticPolicy(spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)),
                               ConstantSchedule(0.0), net_arch=dict(pi=[8], vf=[8])).eval()
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-1.0, -2.0]))
    observations = np.random.default_rng(0).standard_normal((6, 3))
    log_weights, means, stds = quadrotor.policy_mixture(policy)(observations)
    with torch.no_grad():
        truth = policy.get_distribution(torch.as_tensor(observations,
                                                        dtype=torch.float32)).distribution
    assert log_weights.shape == (6, 1) and np.all(log_weights == 0.0)
    np.testing.assert_allclose(means[:, 0], truth.mean.numpy(), rtol=1e-6)
    np.testing.assert_allclose(stds[:, 0], truth.stddev.numpy(), rtol=1e-6)
    follower = quadrotor.ComponentFollowingPolicy.of(policy)
    assert follower.model is policy
    assert follower.follow(observations[None], means[:, 0][None])[0] == 0


def constant_policy(action, obs_dim, std=1e-3):
    """An MDN of one component whose action is N(action, std^2) at every observation."""
    mdn = MDN(obs_dim, 4, (4,), 1)
    with torch.no_grad():
        for layer in (mdn.logits, mdn.means, mdn.log_stds):
            layer.weight.zero_()
        mdn.means.bias.copy_(torch.tensor(action, dtype=torch.float32))
        mdn.log_stds.bias.fill_(np.log(std))
    return mdn.eval()


@pytest.fixture(scope="module")
def course():
    """One condition straight in front of the cylinder (y = 0), both sides planned, with
    placeholder controllers (the sampler only uses their conditions, sides and horizon)."""
    env = gym.make(ENV_ID, **ENV_KWARGS)
    x0 = quadrotor.sample_conditions(env, 1, 0)[0]
    x0[1], x0[6:] = 0.0, 0.0
    obs_dim = env.observation_space.shape[0]
    env.close()
    controller = gps.LinearGaussianController(np.zeros((HORIZON, 4, 12)),
                                              np.zeros((HORIZON, 4)),
                                              np.broadcast_to(np.eye(4), (HORIZON, 4, 4)).copy())
    local = quadrotor.LocalControllers((controller, controller), [0, 0], ("left", "right"),
                                       np.stack([x0, x0]))
    return local, x0, obs_dim


def replay_in_the_env(x0, actions):
    """The states of a fresh env flown from x0 with these actions, to the episode's end."""
    env = gym.make(ENV_ID, **ENV_KWARGS)
    try:
        _, info = env.reset(options={"initial_state": x0})
        states = [info["state"]]
        for action in actions:
            _, _, terminated, truncated, info = env.step(action)
            states.append(info["state"])
            if terminated or truncated:
                break
        return np.array(states), info
    finally:
        env.close()


@pytest.mark.parametrize(("action", "side", "crash"), [
    ((0.67, 0.0, 0.0, 0.0), None, "obstacle"),  # 2 m/s straight at the cylinder
    ((0.67, 0.3, 0.0, 0.0), "left", None),  # and 0.9 m/s to +y: it passes on the left
])
def test_policy_samples_are_the_envs_episodes_assigned_by_side(course, action, side, crash):
    local, x0, obs_dim = course
    sampler = quadrotor.QuadrotorPolicySampler(local, 3, ENV_ID, **ENV_KWARGS)
    sampler.begin(np.random.SeedSequence(5))
    policy = quadrotor.ComponentFollowingPolicy.of(constant_policy(action, obs_dim),
                                                   sampler.actions_for)
    samples, assignment = sampler(0, policy)
    assert samples.states.shape == (6, HORIZON + 1, 12)  # 3 per controller of the condition
    for i, outcome in enumerate(sampler.outcomes[0]):
        assert (outcome.side, outcome.crash_reason) == (side, crash)
        states, info = replay_in_the_env(x0, samples.actions[i])
        assert len(states) == outcome.length + 1 and info["side"] == side
        np.testing.assert_array_equal(samples.states[i, :outcome.length + 1], states)
        if crash is not None:  # held where it crashed, not tumbling on
            assert outcome.length < HORIZON
            np.testing.assert_array_equal(samples.states[i, outcome.length:],
                                          np.broadcast_to(states[-1], (HORIZON + 1 -
                                                                       outcome.length, 12)))
        # a crash before the cylinder goes to the side of the axis it was on at the end
        expected = side or ("left" if states[-1][1] >= 0.0 else "right")
        assert sampler.assigned_sides[0][i] == expected
        assert local.sides[assignment[i]] == expected
    np.testing.assert_array_equal(sampler.actions_for(samples.observations[2:4]),
                                  samples.actions[2:4])
    with pytest.raises(ValueError, match="none of this iteration's samples"):
        sampler.actions_for(samples.observations[:1] + 1.0)


@pytest.mark.slow
def test_policy_samples_are_the_same_on_a_worker_and_when_replayed(course):
    local, _, obs_dim = course
    model = constant_policy((0.67, 0.1, 0.0, 0.0), obs_dim, std=0.2)
    seed = np.random.SeedSequence(9, spawn_key=(1,))

    def draw(executor):
        sampler = quadrotor.QuadrotorPolicySampler(local, 3, ENV_ID, executor=executor,
                                                   **ENV_KWARGS)
        sampler.begin(seed)
        policy = quadrotor.ComponentFollowingPolicy.of(model, sampler.actions_for)
        return sampler, policy, *sampler(0, policy)

    sampler, policy, here, assigned = draw(None)
    with process_pool(1) as pool:
        _, _, there, assigned_there = draw(pool)
    for name in ("states", "actions", "observations", "success"):
        np.testing.assert_array_equal(getattr(here, name), getattr(there, name))
    np.testing.assert_array_equal(assigned, assigned_there)
    # Both sides drawn (std 0.2 spreads the lateral set point around 0.3 m/s).
    phase = quadrotor.mdgps_phase(local, None, quadrotor.DemoSettings(horizon=HORIZON),
                                  kl_step=0.2, policy_sampler=sampler)
    sampler.begin(seed)
    output = phase(1, policy)
    saved = sampler.dataset(output.dataset, {"iteration": 2})
    assert saved.metadata["sampling"] == "policy" and len(saved) == 6
    assert [local.sides[c] for c in saved.metadata["controllers"]] == saved.metadata[
        "assigned_sides"]
    outcomes = list(sampler.outcomes[0])
    sampler.begin(seed, replay=saved)
    replayed, again = sampler(0, policy)
    np.testing.assert_array_equal(replayed.states, here.states)
    np.testing.assert_array_equal(again, assigned)
    assert sampler.outcomes[0] == outcomes


def test_the_policy_sampler_refuses_what_cannot_work(course):
    local, _, obs_dim = course
    with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
        quadrotor.QuadrotorPolicySampler(local, 0)
    sampler = quadrotor.QuadrotorPolicySampler(local, 1, ENV_ID, **ENV_KWARGS)
    policy = quadrotor.ComponentFollowingPolicy.of(constant_policy((0, 0, 0, 0), obs_dim))
    with pytest.raises(RuntimeError, match=r"call begin\(seed\) before sampling"):
        sampler(0, policy)
    sampler.begin(np.random.SeedSequence(0))
    with pytest.raises(ValueError, match="condition must be one of"):
        sampler(1, policy)
    with pytest.raises(ValueError, match=r"ComponentFollowingPolicy\.of"):
        sampler(0, quadrotor.ComponentFollowingPolicy(policy.mixture))
    with pytest.raises(ValueError, match="a sampler of the controllers or a policy_sampler"):
        quadrotor.mdgps_phase(local, None, quadrotor.DemoSettings(horizon=HORIZON), 0.2)


def two_sided_snn(obs_dim):
    """An SNN of one Bernoulli unit, on with probability 1/2 whatever it sees: off flies the
    lateral set point -0.3, on +0.3 (0.67 forward, std 1e-3)."""
    from snn_policy import SNN

    snn = SNN(obs_dim, 4, (1,), (1,), output_std=1e-3)
    with torch.no_grad():
        snn.layers[0].linear.weight.zero_()
        snn.layers[0].linear.bias.zero_()  # sigmoid(0) = 1/2
        snn.output.weight.zero_()
        snn.output.weight[1, 0] = 0.6
        snn.output.bias.copy_(torch.tensor([0.67, -0.3, 0.0, 0.0]))
    return snn.eval()


@pytest.mark.parametrize("draws", ["step", "episode"])
def test_held_draws_keep_each_samples_configuration_for_the_horizon(course, draws):
    local, _, obs_dim = course
    sampler = quadrotor.QuadrotorPolicySampler(local, 3, ENV_ID, draws=draws, **ENV_KWARGS)
    seed = np.random.SeedSequence(5)
    sampler.begin(seed)
    samples, _ = sampler(0, quadrotor.ComponentFollowingPolicy.of(two_sided_snn(obs_dim)))
    lateral = np.sign(samples.actions[:, :, 1])  # +-1: which configuration flew each step
    changes = (np.diff(lateral, axis=1) != 0).sum(axis=1)
    if draws == "step":
        # A fair coin per step: no change in 74 steps has probability 2^-74 per sample.
        assert np.all(changes > 0)
        return
    assert np.all(changes == 0)
    # Each sample's unit is on while its first uniform (its generator's first draw, the
    # sampler's seed key for condition 0) is below 1/2, and it passes on that side.
    children = np.random.SeedSequence(seed.entropy, spawn_key=(0,)).spawn(6)
    on = [np.random.default_rng(child).random() < 0.5 for child in children]
    np.testing.assert_array_equal(lateral[:, 0], np.where(on, 1.0, -1.0))
    assert [o.side for o in sampler.outcomes[0]] == ["left" if u else "right" for u in on]
    assert {"left", "right"} == set(sampler.assigned_sides[0])  # this seed draws both


def test_the_policy_sampler_refuses_unknown_draws(course):
    with pytest.raises(ValueError, match=r"draws must be one of \('step', 'episode'\)"):
        quadrotor.QuadrotorPolicySampler(course[0], 1, ENV_ID, draws="trajectory")
