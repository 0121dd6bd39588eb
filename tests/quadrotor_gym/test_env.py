"""QuadrotorObstacle-v0 against gymnasium's and SB3's checkers, geometry and physics truths."""

import gc
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.utils.passive_env_checker import env_render_passive_checker
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import quadrotor_gym
from quadrotor_gym import QuadrotorObstacleEnv
from quadrotor_gym.obstacle_env import ACTION_MODES, MAX_BEAMS


def level_state(x=0.0, y=0.0, z=1.5, vx=0.0, vy=0.0, yaw=0.0) -> np.ndarray:
    state = np.zeros(12)
    state[[0, 1, 2, 5, 6, 7]] = [x, y, z, yaw, vx, vy]
    return state


def fly(env, state, action=None, max_steps=300):
    """Reset to ``state`` and hold ``action`` (default hover) until the episode ends."""
    env.reset(options={"initial_state": state})
    action = env.unwrapped.dynamics.hover_action if action is None else action
    for step in range(max_steps):
        _, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return step + 1, reward, terminated, truncated, info
    return max_steps, reward, terminated, truncated, info


@pytest.fixture
def env():
    env = QuadrotorObstacleEnv()
    yield env
    env.close()


def test_gymnasium_checker_passes_without_warnings():
    env = gym.make("QuadrotorObstacle-v0", render_mode="rgb_array", render_size=(64, 48))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Where a display is, the render check would open render_mode="human" (a GUI window);
        # the defaults, headless, are checked below.
        gym_check_env(env.unwrapped, skip_render_check=True)
        env_render_passive_checker(env.unwrapped)
    env.close()


def without_display():
    """This process's environment variables without a display."""
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


def test_gymnasium_checker_passes_with_its_defaults_headless():
    # A fresh interpreter without a display: metadata["render_modes"] is decided at import.
    code = (
        "import warnings\n"
        "import gymnasium as gym\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "from quadrotor_gym.obstacle_env import ACTION_MODES\n"
        "warnings.simplefilter('error')\n"
        "for obs_mode in ('full', 'laser'):\n"
        "    for action_mode in ACTION_MODES:\n"
        "        env = gym.make('QuadrotorObstacle-v0', obs_mode=obs_mode,\n"
        "                       action_mode=action_mode, render_size=(32, 24))\n"
        "        check_env(env.unwrapped)\n"
        "        env.close()\n"
        "        print(obs_mode, action_mode, 'passed')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=without_display(),
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("passed") == 2 * len(ACTION_MODES)


@pytest.mark.skipif(sys.platform in ("darwin", "win32"), reason="always has a display")
@pytest.mark.parametrize(("display", "modes"), [(None, ["rgb_array"]),
                                                (":0", ["human", "rgb_array"])])
def test_human_render_mode_is_listed_only_with_a_display(display, modes):
    environment = without_display() | ({"DISPLAY": display} if display else {})
    code = ("from quadrotor_gym.obstacle_env import DEFAULT_METADATA\n"
            "print(' '.join(DEFAULT_METADATA['render_modes']))\n")
    out = subprocess.run([sys.executable, "-c", code], env=environment, check=True,
                         capture_output=True, text=True)
    assert out.stdout.splitlines()[-1].split() == modes  # after PyBullet's build-time line


@pytest.mark.skipif(sys.platform in ("darwin", "win32"), reason="always has a display")
def test_gym_make_human_without_a_display_says_so_instead_of_asking_for_pygame():
    # Before, gym.make fell back to Gymnasium's HumanRendering, which raised
    # DependencyNotInstalled for pygame; now the env's own error names the display.
    code = ("import gymnasium as gym, quadrotor_gym\n"
            "try:\n"
            "    gym.make('QuadrotorObstacle-v0', render_mode='human')\n"
            "except RuntimeError as error:\n"
            "    print('refused:', error)\n")
    out = subprocess.run([sys.executable, "-c", code], env=without_display(), check=True,
                         capture_output=True, text=True)
    assert "refused:" in out.stdout and "DISPLAY is not set" in out.stdout
    assert "rgb_array" in out.stdout and "pygame" not in out.stdout + out.stderr


def test_gym_make_collects_rgb_array_list_frames():
    # gym.make wraps the rgb_array mode in RenderCollection: the class lists its modes.
    env = gym.make("QuadrotorObstacle-v0", render_mode="rgb_array_list", render_size=(16, 12))
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frames = env.render()
    assert len(frames) == 2 and frames[0].shape == (12, 16, 3)
    env.close()


def test_record_video_writes_an_mp4(tmp_path):
    # gymnasium's RecordVideo writes with moviepy; a 64 x 48, 11-frame clip.
    pytest.importorskip("moviepy", reason='RecordVideo needs moviepy: pip install "snnpc[video]"')
    import imageio_ffmpeg  # moviepy's own ffmpeg, to read the clip back
    env = gym.make("QuadrotorObstacle-v0", render_mode="rgb_array", render_size=(64, 48),
                   max_episode_steps=10)
    env = gym.wrappers.RecordVideo(env, str(tmp_path / "videos"),
                                   episode_trigger=lambda episode: True)
    env.reset(seed=0)
    hover = env.unwrapped.dynamics.hover_action
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(hover)
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0
    frames, _seconds = imageio_ffmpeg.count_frames_and_secs(str(videos[0]))
    assert frames == 11  # the reset's frame and one per step
    assert next(imageio_ffmpeg.read_frames(str(videos[0])))["size"] == (64, 48)


@pytest.mark.skipif(sys.platform in ("darwin", "win32"), reason="always has a display")
def test_human_mode_without_display_raises_instead_of_exiting(monkeypatch):
    # Read at construction too (not only at import), so this holds where a display is.
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="display"):
        QuadrotorObstacleEnv(render_mode="human")


@pytest.mark.parametrize("obs_mode, action_mode",
                         [("full", "rotor"), ("laser", "rotor"), ("full", "attitude"),
                          ("laser", "velocity")])
def test_sb3_checker_passes_without_warnings(obs_mode, action_mode):
    env = QuadrotorObstacleEnv(obs_mode=obs_mode, action_mode=action_mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    env.close()


def test_registered_and_makeable_without_import():
    code = (
        "import gymnasium as gym\n"
        "env = gym.make('quadrotor_gym:QuadrotorObstacle-v0')\n"
        "print(env.spec.max_episode_steps, env.observation_space.shape)\n"
        "env.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-2:] == ["300", "(50,)"]
    env = gym.make("QuadrotorObstacle-v0", obs_mode="laser")
    assert env.observation_space.shape == (40,)
    assert env.spec.max_episode_steps == quadrotor_gym.MAX_EPISODE_STEPS
    env.close()


def test_seeded_determinism_over_200_steps():
    envs = [gym.make("QuadrotorObstacle-v0") for _ in range(2)]
    rngs = [np.random.default_rng(7) for _ in range(2)]
    first = [e.reset(seed=123)[0] for e in envs]
    np.testing.assert_array_equal(first[0], first[1])
    hover = envs[0].unwrapped.dynamics.hover_action
    for _ in range(200):
        results = []
        for e, rng in zip(envs, rngs, strict=True):
            obs, reward, terminated, truncated, _ = e.step(hover + rng.uniform(-0.05, 0.05, 4))
            if terminated or truncated:
                obs, _ = e.reset()
            results.append((obs, reward))
        np.testing.assert_array_equal(results[0][0], results[1][0])
        assert results[0][1] == results[1][1]
    other = gym.make("QuadrotorObstacle-v0")
    assert not np.array_equal(other.reset(seed=124)[0], first[0])
    for e in [*envs, other]:
        e.close()


def ray_circle_distances(x, y, yaw, angles, obstacles, max_range):
    """Analytic first hit of each horizontal beam with the circles; also flags beams that
    graze a circle (within 2 cm of tangency) or end within 2 cm of a surface."""
    distances = np.full(len(angles), max_range)
    ambiguous = np.zeros(len(angles), dtype=bool)
    for i, angle in enumerate(angles):
        dx, dy = np.cos(yaw + angle), np.sin(yaw + angle)
        for ox, oy, radius in obstacles:
            fx, fy = x - ox, y - oy
            b = fx * dx + fy * dy
            if b < 0 and abs(abs(fx * dy - fy * dx) - radius) < 0.02:
                ambiguous[i] = True
            disc = b * b - (fx * fx + fy * fy - radius * radius)
            if disc >= 0:
                t = -b - np.sqrt(disc)
                if 0 <= t <= max_range:
                    distances[i] = min(distances[i], t)
                    ambiguous[i] |= abs(t - max_range) < 0.02
    return distances, ambiguous


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"obstacles": [(3.5, 0.0, 0.5), (5.0, 1.5, 0.3)], "n_beams": 25, "laser_fov": 2 * np.pi}],
)
def test_laser_matches_analytic_ray_circle_intersection(kwargs):
    env = QuadrotorObstacleEnv(**kwargs)
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(150):
        state = level_state(rng.uniform(-1, 6), rng.uniform(-2, 2), rng.uniform(0.5, 2.5),
                            yaw=rng.uniform(-np.pi, np.pi))
        state[3:5] = rng.uniform(-0.3, 0.3, 2)  # beams stay horizontal when the body tilts
        x, y = state[0], state[1]
        if any(np.hypot(x - ox, y - oy) < r + 0.4 for ox, oy, r in env.obstacles):
            continue
        _, info = env.reset(options={"initial_state": state})
        truth, ambiguous = ray_circle_distances(
            x, y, state[5], env.laser_angles, env.obstacles, env.laser_range
        )
        # Bullet's GJK ray cast against a cylinder is accurate to a few millimetres.
        np.testing.assert_allclose(info["laser"][~ambiguous], truth[~ambiguous], atol=5e-3)
        checked += int(np.sum(truth[~ambiguous] < env.laser_range))
    assert checked > 200  # many beams really hit something
    env.close()


def test_laser_geometry_attributes(env):
    assert env.laser_angles.shape == (40,)
    assert env.laser_angles[0] == pytest.approx(-np.pi / 2)
    assert env.laser_angles[-1] == pytest.approx(np.pi / 2)
    _, info = env.reset(options={"initial_state": level_state(yaw=np.pi / 2)})
    # Heading +y: the cylinder at (3.5, 0) is to the right, i.e. the most negative angles.
    right = info["laser"][:3]
    assert right.min() == pytest.approx(3.0, abs=5e-3)
    assert np.all(info["laser"][20:] == env.laser_range)


def test_observation_layout(env):
    state = level_state(y=0.2, z=1.7, vx=1.0, yaw=0.3)
    state[3:5] = [0.05, -0.1]
    state[9:12] = [0.1, 0.2, -0.3]
    obs, info = env.reset(options={"initial_state": state})
    assert obs.dtype == np.float32 and obs.shape == (50,)
    np.testing.assert_allclose(obs[:40], info["laser"] / env.laser_range, rtol=1e-6)
    np.testing.assert_allclose(obs[40:43], state[3:6], atol=1e-6)
    R = quadrotor_gym.dynamics.rotation_matrix(state[3:6])
    np.testing.assert_allclose(obs[43:46], R.T @ state[6:9], atol=1e-6)
    np.testing.assert_allclose(obs[46:49], state[9:12], atol=1e-6)
    assert obs[49] == pytest.approx(1.7)
    np.testing.assert_allclose(info["state"], state, atol=1e-12)
    np.testing.assert_allclose(info["position"], state[0:3])
    assert info["quaternion"].shape == (4,)


def test_hover_thrust_holds_altitude(env):
    _, _, terminated, truncated, info = fly(env, level_state(), max_steps=90)
    assert not terminated and not truncated
    np.testing.assert_allclose(info["position"], [0, 0, 1.5], atol=1e-6)
    np.testing.assert_allclose(info["velocity"], 0, atol=1e-6)


def test_flying_into_the_cylinder_crashes(env):
    _steps, reward, terminated, truncated, info = fly(env, level_state(vx=3.0))
    assert terminated and not truncated
    assert info["crashed"] and info["crash_reason"] == "obstacle" and not info["success"]
    # Contact when the propeller envelope touches the surface at x = 3.0.
    assert info["position"][0] == pytest.approx(3.0 - env.params.collision_radius, abs=0.12)
    assert reward < -env.crash_penalty + 1
    assert info["side"] is None


@pytest.mark.parametrize(("y", "side"), [(1.5, "left"), (-1.5, "right")])
def test_passing_the_cylinder_succeeds_on_the_right_side(env, y, side):
    steps, _reward, terminated, _truncated, info = fly(env, level_state(y=y, vx=2.0))
    assert terminated and info["success"] and not info["crashed"]
    assert info["side"] == side
    assert info["position"][0] >= env.goal_x
    assert steps == int(np.ceil(env.goal_x / 2.0 * env.control_hz))


def test_other_crashes_terminate(env):
    falling = level_state(z=0.4)
    falling[8] = -2.0
    assert fly(env, falling)[4]["crash_reason"] == "ground"
    climbing = level_state(z=2.8)
    climbing[8] = 2.0
    assert fly(env, climbing)[4]["crash_reason"] == "altitude"
    assert fly(env, level_state(y=2.8, vy=2.0))[4]["crash_reason"] == "out_of_bounds"
    spinning = level_state()
    spinning[9] = 8.0  # roll rate
    assert fly(env, spinning)[4]["crash_reason"] == "flip"


def test_time_limit_truncates():
    env = gym.make("QuadrotorObstacle-v0", start_velocity=0.0)
    env.reset(seed=0)
    hover = env.unwrapped.dynamics.hover_action
    for _step in range(300):
        _, _, terminated, truncated, info = env.step(hover)
        assert not terminated
    assert truncated and not info["crashed"]
    env.close()


def test_reward_terms(env):
    env.reset(options={"initial_state": level_state(vx=1.5)})
    hover = env.dynamics.hover_action
    _, reward, *_ = env.step(hover)
    assert reward == pytest.approx(1.5 / env.control_hz, rel=1e-6)
    env.reset(options={"initial_state": level_state(vx=1.5)})
    _, reward_busy, *_ = env.step(hover + np.array([0.2, -0.2, 0.2, -0.2]))
    assert reward_busy < reward


def test_two_envs_in_one_process_do_not_interfere():
    rng = np.random.default_rng(9)
    actions = QuadrotorObstacleEnv().dynamics.hover_action + rng.uniform(-0.05, 0.05, (60, 4))
    alone = QuadrotorObstacleEnv()
    alone.reset(seed=1)
    reference = [alone.step(a)[0] for a in actions]
    alone.close()
    a, b = QuadrotorObstacleEnv(), QuadrotorObstacleEnv(obstacle_radius=0.8)
    a.reset(seed=1)
    b.reset(seed=2)
    for i, action in enumerate(actions):
        b.step(-action)
        np.testing.assert_array_equal(a.step(action)[0], reference[i])
    a.close()
    b.close()


def test_vector_env_in_subprocesses_matches_in_process():
    actions = np.tile(QuadrotorObstacleEnv().dynamics.hover_action, (2, 1)).astype(np.float32)
    vec = gym.vector.AsyncVectorEnv([lambda: gym.make("QuadrotorObstacle-v0")] * 2)
    obs, _ = vec.reset(seed=[3, 4])
    for _ in range(20):
        obs, *_ = vec.step(actions)
    vec.close()
    for i, seed in enumerate([3, 4]):
        env = gym.make("QuadrotorObstacle-v0")
        env.reset(seed=seed)
        for _ in range(20):
            single = env.step(actions[i])[0]
        np.testing.assert_array_equal(obs[i], single)
        env.close()


def test_rgb_array_render():
    for camera in ["chase", "top"]:
        env = QuadrotorObstacleEnv(render_mode="rgb_array", camera=camera, render_size=(80, 60))
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (60, 80, 3) and frame.dtype == np.uint8
        assert frame.std() > 5  # not a blank image
        env.close()
    assert QuadrotorObstacleEnv().render() is None


def test_step_before_reset_is_a_clear_error():
    env = QuadrotorObstacleEnv()
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(4))
    env.close()


def test_close_is_idempotent():
    env = QuadrotorObstacleEnv()
    env.close()
    env.close()


def test_bad_actions_raise(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0.0, np.inf, 0.0, 0.0]))
    # Not silently truncated to the real part (numpy's float cast would do that).
    with pytest.raises(ValueError, match=r"action must hold real numbers.*complex"):
        env.step(np.array([0.1 + 1j, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="action must hold real numbers"):
        env.step(["0", "0", "0", "0"])
    # Out-of-range actions are clipped, not rejected.
    _, _, _, _, clipped = env.step(np.full(4, 5.0))
    env.reset(seed=0)
    _, _, _, _, full = env.step(np.ones(4))
    np.testing.assert_allclose(clipped["state"], full["state"])


def test_bad_reset_options_raise(env):
    with pytest.raises(ValueError, match="initial_state"):
        env.reset(options={"initial_state": np.zeros(11)})
    with pytest.raises(ValueError, match="initial_state"):
        env.reset(options={"initial_state": np.full(12, np.nan)})
    with pytest.raises(ValueError, match=r"initial_state must hold real numbers.*complex"):
        env.reset(options={"initial_state": level_state() + 1j})
    with pytest.raises(ValueError, match="initial_state must be an array of shape"):
        env.reset(options={"initial_state": [[0.0] * 6, [0.0] * 5]})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"start": 1})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"obs_mode": "camera"}, "obs_mode"),
        ({"render_mode": "video"}, "render_mode"),
        ({"camera": "side"}, "camera"),
        ({"control_hz": 7}, "control_hz"),
        ({"n_beams": 0}, "n_beams"),
        ({"start_offset": -0.1}, "start_offset"),
        ({"start_velocity": float("nan")}, "start_velocity"),
        ({"action_mode": "rates"}, "action_mode"),
        ({"render_size": (0, 10)}, "render_size"),
        ({"obstacles": [(3.0, 0.0, -1.0)]}, "obstacles"),
        # Each message names the argument and its value.
        ({"laser_range": np.nan}, "laser_range.*nan"),
        ({"laser_range": np.inf}, "laser_range.*inf"),
        ({"laser_fov": 7.0}, "laser_fov.*7.0"),
        ({"cruise_altitude": np.inf}, "cruise_altitude.*inf"),
        ({"cruise_altitude": 0.05}, "cruise_altitude.*0.05"),  # would touch the ground
        ({"cruise_altitude": 3.5}, "cruise_altitude.*max_altitude = 3.0.*3.5"),
        ({"max_altitude": np.nan}, "max_altitude.*nan"),
        ({"max_altitude": 1.0}, "cruise_altitude.*max_altitude = 1.0.*1.5"),  # ordered
        ({"max_altitude": 9.0}, "max_altitude.*9.0"),  # the laser would fly over the cylinders
        ({"crash_penalty": np.nan}, "crash_penalty.*nan"),
        ({"crash_penalty": -1.0}, "crash_penalty.*-1.0"),
        ({"control_cost": np.inf}, "control_cost.*inf"),
        ({"tilt_cost": -0.1}, "tilt_cost.*-0.1"),
        ({"max_tilt": 0.0}, "max_tilt.*0.0"),
        ({"lateral_bound": np.nan}, "lateral_bound.*nan"),
        ({"start_offset": 3.0}, "start_offset.*lateral_bound = 3.0.*3.0"),
        ({"goal_x": np.inf}, "goal_x.*inf"),
        ({"n_beams": 2.5}, "n_beams must be an integer.*2.5"),
        ({"n_beams": True}, "n_beams must be an integer.*True"),
        ({"n_beams": 10**6}, f"n_beams.*{MAX_BEAMS}.*1000000"),
        ({"control_hz": 30.0}, "control_hz must be an integer.*30.0"),
        ({"n_obstacles": 1.5}, "n_obstacles.*1.5"),
        ({"obstacle_radius": 0.0}, "obstacle_radius.*0.0"),
        ({"obstacle_distance": np.nan}, "obstacle_distance.*nan"),
        ({"obstacle_spacing": np.inf}, "obstacle_spacing.*inf"),
        ({"obstacles": [(1, 2)]}, r"obstacles\[0\] must be an \(x, y, radius\) triple.*\(1, 2\)"),
        ({"obstacles": [(3.0, 0.0, 0.5), (5.0, np.nan, 0.5)]}, r"obstacles\[1\] y.*nan"),
        ({"render_size": (64.5, 48)}, r"render_size\[0\].*64.5"),
        ({"render_size": (64,)}, r"render_size.*\(64,\)"),
    ],
)
def test_bad_constructor_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QuadrotorObstacleEnv(**kwargs)


def test_n_beams_up_to_pybullets_batch_ray_test_limit():
    env = QuadrotorObstacleEnv(n_beams=MAX_BEAMS, laser_fov=2 * np.pi)
    obs, info = env.reset(options={"initial_state": level_state()})
    assert obs.shape == (MAX_BEAMS + 10,) and env.observation_space.contains(obs)
    # Every beam has its own hit (none dropped or shifted); 5 mm: Bullet's GJK ray cast
    # against a cylinder is accurate to a few millimetres, as in the analytic test above.
    truth, ambiguous = ray_circle_distances(0.0, 0.0, 0.0, env.laser_angles, env.obstacles,
                                            env.laser_range)
    np.testing.assert_allclose(info["laser"][~ambiguous], truth[~ambiguous], atol=5e-3)
    # The cylinder subtends 2 asin(0.5 / 3.5) = 0.29 rad of the circle: about 750 beams hit it.
    assert np.sum(truth < env.laser_range) > 700
    env.close()
    # Why n_beams stops there: one ray more and PyBullet drops a hit, two more it refuses.
    cid = pb.connect(pb.DIRECT)
    n = MAX_BEAMS + 1
    assert len(pb.rayTestBatch([[0, 0, 0]] * n, [[1, 0, 0]] * n, physicsClientId=cid)) == n - 1
    with pytest.raises(pb.error, match="exceed"):
        pb.rayTestBatch([[0, 0, 0]] * (n + 1), [[1, 0, 0]] * (n + 1), physicsClientId=cid)
    pb.disconnect(physicsClientId=cid)


def test_numpy_scalar_arguments_are_accepted():
    env = QuadrotorObstacleEnv(n_beams=np.int64(16), control_hz=np.int32(60),
                               laser_range=np.float32(4.0))
    assert env.observation_space.shape == (26,) and env.dynamics.substeps == 4
    assert env.laser_range == 4.0
    env.close()


@pytest.mark.parametrize("action_mode", ACTION_MODES)
def test_a_non_finite_physics_state_ends_the_episode_as_diverged(action_mode):
    env = QuadrotorObstacleEnv(action_mode=action_mode)
    state = level_state()
    state[9] = 1e300  # roll rate: finite, but Bullet's update of it overflows to NaN
    start_obs, start = env.reset(options={"initial_state": state})
    assert env.observation_space.contains(start_obs)  # the rate is clipped to its bound
    obs, reward, terminated, truncated, info = env.step(env.dynamics.hover_action)
    assert np.all(np.isnan(env._physics_state()[0]))  # PyBullet's state really diverged
    assert terminated and not truncated
    assert info["crashed"] and info["crash_reason"] == "diverged" and not info["success"]
    assert reward == -env.crash_penalty
    # The observation and info are those of the last finite state, here the initial one.
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs, start_obs)
    np.testing.assert_array_equal(info["state"], start["state"])
    np.testing.assert_array_equal(env.state(), start["state"])
    env.close()


def test_reset_after_divergence_flies_as_a_fresh_env():
    env, fresh = QuadrotorObstacleEnv(), QuadrotorObstacleEnv()
    state = level_state()
    state[9] = 1e300
    env.reset(options={"initial_state": state})
    assert env.step(env.dynamics.hover_action)[4]["crash_reason"] == "diverged"
    hover = fresh.dynamics.hover_action
    np.testing.assert_array_equal(env.reset(seed=3)[0], fresh.reset(seed=3)[0])
    for _ in range(30):  # bit-identical: no NaN is left anywhere in the world
        np.testing.assert_array_equal(env.step(hover)[0], fresh.step(hover)[0])
    env.close()
    fresh.close()


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # numpy's, true
def test_initial_state_pybullet_cannot_hold_finite_is_refused(env):
    state = level_state(yaw=np.pi / 4)
    state[9:11] = 1.7e308  # finite, but the world-frame rate PyBullet stores overflows
    with pytest.raises(ValueError, match=r"initial_state.*not finite in PyBullet"):
        env.reset(options={"initial_state": state})
    with pytest.raises(gym.error.ResetNeeded):
        env.step(env.dynamics.hover_action)
    obs, _ = env.reset(options={"initial_state": level_state()})  # and the env still works
    assert env.observation_space.contains(obs)


def connected(cid):
    return pb.getConnectionInfo(physicsClientId=cid)["isConnected"] == 1


@pytest.mark.parametrize("make", [QuadrotorObstacleEnv, lambda: gym.make("QuadrotorObstacle-v0")],
                         ids=["bare", "gym.make"])
def test_an_env_dropped_without_close_frees_its_pybullet_client(make):
    env = make()
    env.reset(seed=0)
    cid = env.unwrapped._client
    assert connected(cid)
    del env
    gc.collect()
    assert not connected(cid)


def test_close_then_garbage_collection_leaves_a_later_env_alone():
    first = QuadrotorObstacleEnv()
    first.close()
    first.close()
    second = QuadrotorObstacleEnv()  # PyBullet usually hands out the freed client id again
    cid = second._client
    del first
    gc.collect()
    assert connected(cid)
    second.reset(seed=0)
    assert not second.step(second.dynamics.hover_action)[2]
    second.close()
    assert not connected(cid)


def test_configurable_scene():
    env = QuadrotorObstacleEnv(n_obstacles=2, obstacle_distance=3.0, obstacle_radius=0.4,
                               obstacle_spacing=2.5, control_hz=60, n_beams=16)
    assert env.obstacles == [(3.0, 0.0, 0.4), (5.5, 0.0, 0.4)]
    assert env.goal_x == pytest.approx(9.0)
    assert env.dynamics.dt == pytest.approx(1 / 60) and env.dynamics.substeps == 4
    assert env.observation_space.shape == (26,)
    env.close()
