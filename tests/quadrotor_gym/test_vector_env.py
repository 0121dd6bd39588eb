"""PyBulletVectorEnv against single QuadrotorObstacleEnvs (the truth) and gymnasium's vector API."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space

import quadrotor_gym  # noqa: F401  # registers the env
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import _WORLD_GROUP, ACTION_MODES, MAX_BEAMS
from quadrotor_gym.vector_entry import make_vector_env
from quadrotor_gym.vector_env import PyBulletVectorEnv

# Tolerances. The vector env does each vehicle's physics and laser with the same floating-point
# operations as the single env, and its rewards, crash rules, observations and infos from
# Bullet's own orientation with the same elementwise math (Python's squares and acos), so all
# of them come out equal bit for bit (`test_every_output_is_the_single_envs_bit_for_bit`). The
# tolerances of the other tests allow round-off, for a numpy or Bullet build that orders a
# sum differently:
STATE_ATOL = 1e-9  # m, rad, m/s, rad/s: round-off grown over 40 steps, far below any effect
OBS_RTOL = 1e-6  # float32 observations: a few ulps (2**-23 = 1.2e-7 relative)
REWARD_ATOL = 1e-12  # a reward is of order 0.1-100: a few ulps
QUATERNION_ATOL = 1e-12


def level(x=0.0, y=0.0, z=1.5, vx=0.0, vz=0.0) -> np.ndarray:
    state = np.zeros(12)
    state[[0, 1, 2, 6, 8]] = [x, y, z, vx, vz]
    return state


def random_actions(env, rng, steps) -> np.ndarray:
    """(steps, N, 4) float32 actions about the mode's hover action."""
    hover = env.dynamics.hover_action
    return (hover + rng.uniform(-0.2, 0.2, (steps, env.num_envs, 4))).astype(np.float32)


def single_rollouts(kwargs, starts, seed, actions, max_episode_steps):
    """What N single envs give under gymnasium's NEXT_STEP autoreset, row by row.

    Env ``i`` is reset with ``seed + i`` at ``starts[i]``; the step after an episode ends resets
    it (its generator draws the new start) and reports its reset observation, reward 0.
    """
    envs = [gym.make("QuadrotorObstacle-v0", max_episode_steps=max_episode_steps, **kwargs)
            for _ in starts]
    first = [env.reset(seed=seed + i, options={"initial_state": x0})
             for i, (env, x0) in enumerate(zip(envs, starts, strict=True))]
    done = [False] * len(envs)
    steps = []
    for row in actions:
        results = []
        for i, (env, action) in enumerate(zip(envs, row, strict=True)):
            if done[i]:
                obs, info = env.reset()
                results.append((obs, 0.0, False, False, info))
            else:
                results.append(env.step(action))
            done[i] = results[-1][2] or results[-1][3]
        steps.append(results)
    for env in envs:
        env.close()
    return first, steps


def assert_rows_equal(vector_obs, vector_info, single, rows=None):
    """Vector rows against single envs' ``(obs, info)`` or step tuples."""
    for i, result in enumerate(single):
        obs, info = result[0], result[-1]
        np.testing.assert_allclose(vector_obs[i], obs, rtol=OBS_RTOL, atol=0)
        np.testing.assert_allclose(vector_info["state"][i], info["state"], rtol=0,
                                   atol=STATE_ATOL)
        np.testing.assert_allclose(vector_info["quaternion"][i], info["quaternion"], rtol=0,
                                   atol=QUATERNION_ATOL)
        for key in ("crashed", "crash_reason", "success", "side"):
            assert vector_info[key][i] == info[key], (key, i)


@pytest.mark.parametrize("obs_mode", ["full", "laser"])
@pytest.mark.parametrize("action_mode", ACTION_MODES)
def test_vehicles_fly_as_single_envs(action_mode, obs_mode):
    """Crashes into the cylinder and the ground, a time limit, autoresets, flight after them."""
    kwargs = {"action_mode": action_mode, "obs_mode": obs_mode}
    rng = np.random.default_rng(3)
    starts = np.stack([
        level(x=2.0, vx=2.5),  # into the cylinder (its near side at x = 2.62 with the body)
        level(z=0.3, vz=-2.0),  # into the ground
        level(y=0.2, vx=0.5),
        level(y=-0.25),
    ])
    steps, limit = 40, 25
    env = PyBulletVectorEnv(len(starts), max_episode_steps=limit, **kwargs)
    actions = random_actions(env, rng, steps)
    first, reference = single_rollouts(kwargs, starts, 11, actions, limit)
    obs, info = env.reset(seed=11, options={"initial_state": starts})
    assert_rows_equal(obs, info, first)
    reasons, truncations = set(), 0
    for row, single in zip(actions, reference, strict=True):
        obs, rewards, terminated, truncated, info = env.step(row)
        assert_rows_equal(obs, info, single)
        np.testing.assert_allclose(rewards, [s[1] for s in single], rtol=0, atol=REWARD_ATOL)
        np.testing.assert_array_equal(terminated, [s[2] for s in single])
        np.testing.assert_array_equal(truncated, [s[3] for s in single])
        reasons |= {r for r in info["crash_reason"] if r is not None}
        truncations += int(truncated.sum())
    env.close()
    assert {"obstacle", "ground"} <= reasons  # the scenario did what it is for
    assert truncations >= 1


@pytest.mark.parametrize("obs_mode", ["full", "laser"])
@pytest.mark.parametrize("action_mode", ACTION_MODES)
def test_every_output_is_the_single_envs_bit_for_bit(action_mode, obs_mode):
    """Not one ulp apart: each vehicle gets the single env's forces from the same float code.

    The onboard loop is the single env's (`hold`, on the state read by the same
    `body_state`), the wrench the same floats, and Bullet steps each body on its own; the laser
    casts the same beams. Rewards, crash rules, observations and quaternions come from Bullet's
    rotation and quaternion with squares and arc cosines on Python floats, as the single env's
    (numpy's ``**2`` and ``arccos`` differ in the last bit for some arguments: on the Euler
    angles with numpy, about 300 of these rows' rewards differed by an ulp). Saturating actions
    and a start heading back (yaw 3.1 rad: yaw errors wrap past pi) take the loops through
    their branches; crashes into the cylinder and the ground and the time limit end episodes.
    """
    kwargs = {"action_mode": action_mode, "obs_mode": obs_mode}
    starts = np.stack([level(y=0.2, vx=0.5), level(x=1.0, y=-0.25), level(x=0.5),
                       level(x=2.0, vx=2.5), level(z=0.3, vz=-2.0)])
    starts[2, 5] = 3.1
    rng = np.random.default_rng(9)
    env = PyBulletVectorEnv(len(starts), max_episode_steps=30, **kwargs)
    actions = random_actions(env, rng, 60)
    actions[::4] = rng.uniform(-1.5, 1.5, actions[::4].shape)
    first, reference = single_rollouts(kwargs, starts, 11, actions, 30)
    obs, info = env.reset(seed=11, options={"initial_state": starts})
    results = [((obs, info), first)]
    for row in actions:
        results.append((env.step(row), reference[len(results) - 1]))
    env.close()
    reasons = set()
    for ours, single in results:
        info = ours[-1]
        for i, result in enumerate(single):
            np.testing.assert_array_equal(ours[0][i], result[0])
            for k in range(1, len(ours) - 1):  # reward, terminated, truncated
                assert ours[k][i] == result[k], (k, i)
            for key in ("state", "laser", "quaternion", "position", "velocity",
                        "angular_velocity"):
                np.testing.assert_array_equal(info[key][i], result[-1][key])
            for key in ("crashed", "crash_reason", "success", "side"):
                assert info[key][i] == result[-1][key], (key, i)
        reasons |= {r for r in info["crash_reason"] if r is not None}
    assert any((info["laser"] < env.laser_range).any() for (*_, info), _ in results)  # hits
    assert {"obstacle", "ground"} <= reasons  # the scenario did what it is for


def test_seeded_starts_are_single_envs_seeded_s_plus_i():
    env = PyBulletVectorEnv(3, start_velocity=0.5)
    single = QuadrotorObstacleEnv(start_velocity=0.5)
    _, info = env.reset(seed=40)
    for i in range(3):
        np.testing.assert_array_equal(info["state"][i], single.reset(seed=40 + i)[1]["state"])
    # A reset without a seed draws on from each vehicle's generator, as a single env's does.
    _, info = env.reset()
    _, again = env.reset(seed=[7, None, 9])
    for i, seed in enumerate([7, 8, 9]):
        single.reset(seed=40 + i)
        np.testing.assert_array_equal(info["state"][i], single.reset()[1]["state"])
        if i != 1:
            np.testing.assert_array_equal(again["state"][i], single.reset(seed=seed)[1]["state"])
    env.close()
    single.close()


def test_a_vehicle_flies_alone_whatever_others_do_at_its_place():
    """Other vehicles at the very same state, flying other actions or diverging, change nothing.

    Exact equality: each vehicle's dynamics in Bullet is its own (they never collide, so they
    never share a contact or a constraint) and rays skip the vehicles' collision group, so the
    same operations run on the same numbers whatever else is in the world.
    """
    rng = np.random.default_rng(5)
    start = level(x=1.0, y=0.1, vx=1.5)
    diverging = start.copy()
    diverging[9] = 1e300  # a roll rate whose update overflows to NaN in Bullet
    alone = PyBulletVectorEnv(1, action_mode="attitude")
    # Finished vehicles wait in the world: the diverged one stays non-finite in Bullet.
    crowd = PyBulletVectorEnv(3, action_mode="attitude", autoreset_mode=AutoresetMode.DISABLED)
    alone.reset(options={"initial_state": start[None]})
    crowd.reset(options={"initial_state": np.stack([start, start, diverging])})
    actions = random_actions(crowd, rng, 60)
    for step, row in enumerate(actions):
        obs, _, terminated, _, info = alone.step(row[:1])
        crowd_obs, _, _, _, crowd_info = crowd.step(row)
        if step == 0:
            assert crowd_info["crash_reason"][2] == "diverged"
        np.testing.assert_array_equal(crowd_obs[0], obs[0])
        np.testing.assert_array_equal(crowd_info["state"][0], info["state"][0])
        if terminated[0]:
            break
    assert step > 20  # it flew a while, through the other two
    alone.close()
    crowd.close()


def test_laser_equals_the_single_envs_near_the_cylinder():
    """Beams left out (far from every cylinder) read as misses, the rest as PyBullet casts them."""
    rng = np.random.default_rng(8)
    n = 64
    states = np.zeros((n, 12))
    states[:, 0] = rng.uniform(1.0, 3.4, n)
    states[:, 1] = rng.uniform(-1.5, 1.5, n)
    states[:, 2] = rng.uniform(0.3, 2.9, n)
    states[:, 5] = rng.uniform(-0.8, 0.8, n)
    env = PyBulletVectorEnv(n)
    _, info = env.reset(options={"initial_state": states})
    single = QuadrotorObstacleEnv()
    for i in range(n):
        # Exactly: the same beams, as the same floats, into the same Bullet ray test.
        np.testing.assert_array_equal(
            info["laser"][i], single.reset(options={"initial_state": states[i]})[1]["laser"])
    assert (info["laser"] < env.laser_range).any(axis=1).mean() > 0.5  # most see the cylinder
    env.close()
    single.close()


@pytest.mark.parametrize(("gap", "hit"), [(0.0005, True), (0.002, False), (0.01, False),
                                          (0.05, False)])
def test_pybullet_sees_no_cylinder_a_millimetre_off(gap, hit):
    """Why a beam farther than 5 cm from every cylinder need not be cast.

    PyBullet's ray test (a convex cast) reports hits up to about 1 mm outside a cylinder, never
    farther: beams that pass ``gap`` outside it, from random places, all hit or all miss.
    """
    env = QuadrotorObstacleEnv()
    env.reset(seed=0)
    ox, oy, radius = env.obstacles[0]
    rng = np.random.default_rng(2)
    starts, ends = [], []
    for _ in range(300):
        bearing, distance = rng.uniform(0, 2 * np.pi), rng.uniform(0.9, 4.5)
        px, py, z = ox + distance * math.cos(bearing), oy + distance * math.sin(bearing), 1.5
        heading = bearing + math.pi + rng.choice([-1, 1]) * math.asin((radius + gap) / distance)
        starts.append([px, py, z])
        ends.append([px + 5 * math.cos(heading), py + 5 * math.sin(heading), z])
    hits = pb.rayTestBatch(starts, ends, collisionFilterMask=_WORLD_GROUP,
                           physicsClientId=env._client)
    assert {h[0] >= 0 for h in hits} == {hit}
    env.close()


def test_more_beams_than_one_ray_batch_holds():
    """6 vehicles x 16383 beams, a sixth on the cylinder: several rayTestBatch calls."""
    kwargs = {"n_beams": MAX_BEAMS, "laser_fov": 2 * math.pi}
    states = np.stack([level(x=2.6, y=y) for y in (-0.5, -0.3, -0.1, 0.1, 0.3, 0.5)])
    env = PyBulletVectorEnv(len(states), **kwargs)
    _, info = env.reset(options={"initial_state": states})
    single = QuadrotorObstacleEnv(**kwargs)
    hits = 0
    for i, state in enumerate(states):
        laser = single.reset(options={"initial_state": state})[1]["laser"]
        np.testing.assert_array_equal(info["laser"][i], laser)
        hits += int((laser < env.laser_range).sum())
    assert hits > MAX_BEAMS  # the beams cast did not fit one call
    env.close()
    single.close()


def test_matches_gymnasiums_sync_vector_env():
    """Spaces, infos (keys, dtypes, masks), seeding and NEXT_STEP autoreset, as SyncVectorEnv."""
    n, limit = 3, 12
    sync = SyncVectorEnv([lambda: gym.make("QuadrotorObstacle-v0", max_episode_steps=limit)] * n)
    env = PyBulletVectorEnv(n, max_episode_steps=limit)
    assert env.single_observation_space == sync.single_observation_space
    assert env.single_action_space == sync.single_action_space
    assert env.observation_space == batch_space(env.single_observation_space, n)
    assert env.action_space == batch_space(env.single_action_space, n)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    env.action_space.seed(0)
    results = [(env.reset(seed=1), sync.reset(seed=1))]
    for _ in range(30):
        actions = env.action_space.sample()
        results.append((env.step(actions), sync.step(actions)))
    for ours, theirs in results:
        assert env.observation_space.contains(ours[0])
        for a, b in zip(ours[:-1], theirs[:-1], strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=OBS_RTOL, atol=REWARD_ATOL)
        info, sync_info = ours[-1], theirs[-1]
        assert info.keys() == sync_info.keys()
        for key, value in sync_info.items():
            assert info[key].dtype == value.dtype and info[key].shape == value.shape, key
            if value.dtype == object or value.dtype == bool:
                np.testing.assert_array_equal(info[key], value)
    assert sum(step[0][2].sum() + step[0][3].sum() for step in results[1:]) >= n  # resets ran
    env.close()
    sync.close()


def test_reset_mask_resets_only_those_vehicles():
    env = PyBulletVectorEnv(3)
    env.reset(seed=0)
    env.step(np.tile(env.dynamics.hover_action, (3, 1)))
    flown = env.step(np.tile(env.dynamics.hover_action, (3, 1)))[0]
    mask = np.array([False, True, False])
    again, info = env.reset(options={"reset_mask": mask,
                                     "initial_state": np.tile(level(y=0.5), (3, 1))})
    np.testing.assert_array_equal(again[~mask], flown[~mask])
    np.testing.assert_array_equal(info["_state"], mask)
    np.testing.assert_array_equal(info["state"][1], level(y=0.5))
    env.close()


def test_disabled_autoreset_leaves_finished_vehicles_waiting():
    hover = QuadrotorObstacleEnv().dynamics.hover_action
    starts = np.stack([level(z=0.3, vz=-2.0), level(y=0.2)])
    env = PyBulletVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED)
    assert env.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    env.reset(options={"initial_state": starts})
    single = QuadrotorObstacleEnv()
    single.reset(options={"initial_state": starts[1]})
    ended, waited = None, 0
    for _ in range(30):
        obs, rewards, terminated, truncated, info = env.step(np.tile(hover, (2, 1)))
        np.testing.assert_array_equal(obs[1], single.step(hover)[0])
        if ended is None and terminated[0]:
            ended = obs[0].copy()
            assert info["crash_reason"][0] == "ground"
        elif ended is not None:  # waiting: nothing new on its row
            np.testing.assert_array_equal(obs[0], ended)
            assert rewards[0] == 0 and not terminated[0] and not truncated[0]
            assert not info["_state"][0] and info["_state"][1]
            waited += 1
    assert waited > 20
    # Reset, it flies as a fresh single env (exactly: see test_vehicles_fly_as_single_envs).
    obs, info = env.reset(options={"reset_mask": np.array([True, False]),
                                   "initial_state": np.stack([level(vx=1.0), level()])})
    fresh = QuadrotorObstacleEnv()
    np.testing.assert_array_equal(obs[0], fresh.reset(options={"initial_state": level(vx=1.0)})[0])
    for _ in range(10):
        obs, _, _, _, info = env.step(np.tile(hover, (2, 1)))
        assert info["_state"].all()
        np.testing.assert_array_equal(obs[0], fresh.step(hover)[0])
    fresh.close()
    env.close()
    single.close()


@pytest.mark.parametrize("n", [1, 3])
def test_steps_after_every_vehicle_ended_at_once(n):
    """NEXT_STEP: every vehicle truncated on the same step, so the next step flies none."""
    kwargs, limit = {"action_mode": "attitude"}, 4
    starts = np.stack([level(y=0.1 * i) for i in range(n)])
    env = PyBulletVectorEnv(n, max_episode_steps=limit, **kwargs)
    actions = random_actions(env, np.random.default_rng(0), 3 * limit + 2)
    _, reference = single_rollouts(kwargs, starts, 5, actions, limit)
    env.reset(seed=5, options={"initial_state": starts})
    for row, single in zip(actions, reference, strict=True):
        obs, rewards, terminated, truncated, info = env.step(row)
        for i, result in enumerate(single):
            np.testing.assert_array_equal(obs[i], result[0])
            assert (rewards[i], terminated[i], truncated[i]) == result[1:4]
            np.testing.assert_array_equal(info["state"][i], result[-1]["state"])
    env.close()


def test_finished_vehicles_wait_clear_of_every_contact_for_as_long_as_it_takes():
    """DISABLED: both crash, then 2,000 steps (67 s) fly none; the parked bodies are put back.

    Unheld, a body parked at 10 km would fall about 6 km in that time (Bullet clamps its speed
    to 100 m/s); put back every 1,000 steps it falls at most 2.9 km at a time.
    """
    env = PyBulletVectorEnv(2, max_episode_steps=None, autoreset_mode=AutoresetMode.DISABLED)
    env.reset(options={"initial_state": np.stack([level(z=0.3, vz=-2.0)] * 2)})
    off = np.full((2, 4), -1.0)  # rotors off
    ended = None
    for _ in range(2000):
        obs, rewards, terminated, _, info = env.step(off)
        if ended is None:
            if terminated.all():  # both crash on the same step: the same start
                ended = obs.copy()
        else:
            np.testing.assert_array_equal(obs, ended)
            assert not (rewards.any() or terminated.any() or info["_state"].any())
    assert ended is not None
    client = env._client
    for body in env._vehicles:  # far above the course, touching nothing
        assert pb.getBasePositionAndOrientation(body, client)[0][2] > 7000.0
        assert pb.getContactPoints(bodyA=body, physicsClientId=client) == ()
    env.close()


def test_make_vec_uses_the_vector_entry_point():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. gymnasium's check of the autoreset metadata
        env = gym.make_vec("QuadrotorObstacle-v0", num_envs=2,
                           vectorization_mode="vector_entry_point", action_mode="velocity")
    assert isinstance(env, PyBulletVectorEnv)
    assert env.max_episode_steps == 300 and env.action_mode == "velocity"
    env.close()
    env = gym.make_vec("QuadrotorObstacle-v0", num_envs=2, max_episode_steps=5, obs_mode="laser")
    assert isinstance(env, PyBulletVectorEnv)
    assert env.max_episode_steps == 5 and env.single_observation_space.shape == (40,)
    env.close()
    from quadrotor_gym.analytic_twin import AnalyticVectorEnv

    env = gym.make_vec("QuadrotorObstacle-v0", num_envs=2,
                       vectorization_mode="vector_entry_point", backend="analytic")
    assert isinstance(env, AnalyticVectorEnv)
    env.close()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"num_envs": 0}, "num_envs must be an integer >= 1"),
    ({"num_envs": 2.0}, "num_envs must be an integer"),
    ({"num_envs": True}, "num_envs must be an integer"),
    ({"num_envs": 2, "backend": "bullet"}, "unknown backend 'bullet'"),
    ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps must be an integer"),
    ({"num_envs": 2, "render_mode": "rgb_array"}, "does not render"),
    ({"num_envs": 2, "autoreset_mode": "SameStep"}, "autoreset_mode must be one of"),
    ({"num_envs": 2, "autoreset_mode": "sometimes"}, "autoreset_mode must be one of"),
    ({"num_envs": 2, "action_mode": "thrust"}, "unknown action_mode"),
])
def test_bad_construction_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_vector_env(**kwargs)


def test_bad_steps_and_resets_are_clear_errors():
    env = PyBulletVectorEnv(2)
    with pytest.raises(ResetNeeded):
        env.step(np.zeros((2, 4)))
    env.reset(seed=0)
    for actions, match in [(np.zeros(4), r"shape \(2, 4\)"), (np.zeros((3, 4)), r"shape \(2, 4\)"),
                           (np.full((2, 4), np.nan), "finite"),
                           (np.array([["a"] * 4] * 2), "real numbers"),
                           ([[0.0] * 4, [0.0] * 3], r"shape \(2, 4\)")]:
        with pytest.raises(ValueError, match=match):
            env.step(actions)
    for options, error, match in [
        ({"initial_state": np.zeros(12)}, ValueError, r"shape \(2, 12\)"),
        ({"start": 0}, ValueError, "unknown reset options"),
        ({"reset_mask": [True, False]}, TypeError, "bool numpy array"),
        ({"reset_mask": np.zeros(2, dtype=bool)}, ValueError, "a True entry"),
    ]:
        with pytest.raises(error, match=match):
            env.reset(options=options)
    with pytest.raises(ValueError, match="need 2 seeds"):
        env.reset(seed=[1, 2, 3])
    state = level()
    # Finite, but the world-frame rate PyBullet stores overflows.
    state[5], state[9:11] = np.pi / 4, 1.7e308
    with (pytest.warns(RuntimeWarning, match="overflow"),
          pytest.raises(ValueError, match=r"vehicles \[1\] are not finite")):
        env.reset(options={"initial_state": np.stack([level(), state])})
    with pytest.raises(ResetNeeded):
        env.step(np.zeros((2, 4)))
    env.close()
    env.close()  # closing twice does nothing
