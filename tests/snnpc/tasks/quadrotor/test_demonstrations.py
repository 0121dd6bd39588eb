"""iLQG demonstrations on QuadrotorObstacle-v0: conditions, both sides from one state, rollouts
(with their rewards, end flags and final observations) replayed in PyBullet, noise against the
recorded covariance, identical results for any worker count, the GPS loop and the ``snnpc demos``
command."""

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import gps
import quadrotor_gym  # noqa: F401 (registers QuadrotorObstacle-v0)
from snnpc.cli import main
from snnpc.tasks import quadrotor
from snnpc.tasks.quadrotor import demonstrations, solver

ENV_ID = "QuadrotorObstacle-v0"
STEP_ARRAYS = ("observations", "actions", "action_means", "action_covariances", "states",
               "rewards")
OUTCOME_ARRAYS = ("final_observations", "terminated", "truncated")


@pytest.fixture(scope="module")
def env():
    environment = gym.make(ENV_ID)
    yield environment
    environment.close()


@pytest.fixture(scope="module")
def dataset():
    """A full collection (about 1 s): the tests that use it are marked slow."""
    return quadrotor.collect_demonstrations(n_conditions=2, n_rollouts=2, seed=7, progress=False)


@pytest.fixture(scope="module")
def axis_solutions(env):
    """Both sides from a start exactly on the cylinder's axis, at rest."""
    x0 = np.zeros(12)
    x0[2] = env.unwrapped.cruise_altitude
    return {side: quadrotor.solve_condition(env, x0, side) for side in ("left", "right")}


def without_timings(metadata):
    metadata = {key: value for key, value in metadata.items() if key != "timings"}
    metadata["solutions"] = [
        {side: {k: v for k, v in solution.items() if k not in ("solve_time", "timings")}
         for side, solution in condition.items()} for condition in metadata["solutions"]]
    return metadata


def assert_same_datasets(a, b):
    assert len(a) == len(b)
    for name in STEP_ARRAYS:
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=name)
    for name in OUTCOME_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.condition_ids, b.condition_ids)
    np.testing.assert_array_equal(a.success, b.success)
    np.testing.assert_array_equal(a.modes, b.modes)
    assert a.mode_names == b.mode_names and a.crash_reasons == b.crash_reasons
    assert without_timings(a.metadata) == without_timings(b.metadata)


# ----------------------------------------------------------------------------- conditions
def test_sample_conditions_follow_the_env_reset_distribution_and_seed(env):
    states = quadrotor.sample_conditions(env, 60, seed=3)
    scene = env.unwrapped
    assert states.shape == (60, 12)
    np.testing.assert_array_equal(states[:, 0], 0.0)
    np.testing.assert_allclose(states[:, 2], scene.cruise_altitude)
    np.testing.assert_allclose(states[:, 3:6], 0.0, atol=1e-12)
    np.testing.assert_allclose(states[:, 9:12], 0.0, atol=1e-12)
    assert np.abs(states[:, 1]).max() <= scene.start_offset
    assert np.abs(states[:, 6:9]).max() <= scene.start_velocity + 1e-9
    assert states[:, 1].min() < -0.1 and states[:, 1].max() > 0.1  # both sides of the axis
    np.testing.assert_array_equal(quadrotor.sample_conditions(env, 60, seed=3), states)
    assert not np.array_equal(quadrotor.sample_conditions(env, 60, seed=4), states)
    with pytest.raises(ValueError, match="n must be a positive integer"):
        quadrotor.sample_conditions(env, 0, seed=3)


# --------------------------------------------------------------------------------- solves
def test_one_state_is_solved_on_both_sides(env, axis_solutions):
    scene = env.unwrapped
    cost = quadrotor.obstacle_cost(env)
    ox, oy, _ = scene.obstacles[0]
    lateral = {}
    for side, solution in axis_solutions.items():
        result = solution.result
        assert solution.nominal_side == side and result.converged, result.reason
        assert solution.guided is not None and solution.guided.converged
        assert cost.clearance_violation(result.X).max() < 0.0  # outside radii + margin
        assert result.X[:, 0].max() > scene.goal_x  # the goal is crossed before the horizon
        assert np.abs(result.U).max() < 0.8  # off the clip
        at_cylinder = int(np.flatnonzero(result.X[:, 0] >= ox)[0])
        lateral[side] = result.X[at_cylinder, 1] - oy
    # the scene is mirror-symmetric and the vehicle nearly so: the two passes mirror each other
    assert lateral["left"] > 1.0 and lateral["right"] < -1.0
    assert abs(lateral["left"] + lateral["right"]) < 0.1
    summary = axis_solutions["left"].summary()
    assert summary["nominal_side"] == "left" and summary["guided_iterations"] >= 1
    with pytest.raises(ValueError, match="side must be"):
        quadrotor.solve_condition(env, np.zeros(12), "up")


def test_finite_difference_dynamics_give_the_same_solve(env, axis_solutions):
    reference = axis_solutions["right"]
    naive = quadrotor.solve_condition(env, reference.x0, "right",
                                dynamics=gps.FiniteDifferenceDynamics(env.unwrapped.dynamics))
    assert naive.nominal_side == "right"
    np.testing.assert_allclose(naive.result.cost, reference.result.cost, rtol=1e-4)


def test_rollout_holds_the_last_gains_past_the_horizon(env, axis_solutions):
    full = axis_solutions["left"].controller()
    short = gps.LinearGaussianController(full.K[:10], full.k[:10], full.covariance[:10])
    rollout = quadrotor.rollout_controller(env, short, axis_solutions["left"].x0,
                                     np.random.default_rng(0))
    steps = rollout.actions.shape[0]
    assert steps > 20
    assert rollout.rewards.shape == (steps,) and rollout.final_observation.shape == (50,)
    assert np.all(np.isfinite(rollout.rewards)) and rollout.final_observation.dtype == np.float64
    # Neither goal nor crash with the short controller: the 300-step time limit truncates it.
    assert (rollout.terminated, rollout.truncated, steps) == (False, True, 300)
    np.testing.assert_array_equal(rollout.action_covariances[10:],
                                  np.broadcast_to(full.covariance[9], (steps - 10, 4, 4)))
    np.testing.assert_allclose(rollout.action_means[10:],
                               rollout.states[10:steps] @ full.K[9].T + full.k[9])
    np.testing.assert_allclose(rollout.action_means[:10],
                               np.einsum("tmn,tn->tm", full.K[:10], rollout.states[:10])
                               + full.k[:10])


# ---------------------------------------------------------------------------- collection
@pytest.mark.slow
def test_dataset_shapes_sides_and_metadata(dataset):
    assert len(dataset) == 4
    np.testing.assert_array_equal(dataset.condition_ids, [0, 0, 1, 1])
    # Alternating, from each state; modes of the mode names ("left", "right").
    assert dataset.mode_labels == ("left", "right", "right", "left")
    np.testing.assert_array_equal(dataset.modes, [0, 1, 1, 0])
    assert dataset.mode_names == ("left", "right")
    assert dataset.success.all() and dataset.crash_reasons == (None,) * 4
    for i in range(4):
        steps = dataset.lengths[i]
        assert 100 < steps < 150
        assert dataset.observations[i].shape == (steps, 50)
        assert dataset.actions[i].shape == dataset.action_means[i].shape == (steps, 4)
        assert dataset.action_covariances[i].shape == (steps, 4, 4)
        assert dataset.states[i].shape == (steps + 1, 12)
        assert dataset.rewards[i].shape == (steps,)
        assert np.abs(dataset.actions[i]).max() <= 1.0
        assert dataset.states[i][-1, 0] >= dataset.metadata["scene"]["goal_x"]
    assert dataset.final_observations.shape == (4, 50)
    assert dataset.terminated.all() and not dataset.truncated.any()  # every one reached the goal
    metadata = dataset.metadata
    assert metadata["env_id"] == ENV_ID and metadata["env_kwargs"] == {}
    assert metadata["seed"] == 7 and metadata["planned_sides"] == list(dataset.mode_labels)
    assert metadata["settings"]["temperature"] == quadrotor.DemoSettings().temperature
    assert metadata["cost"]["weights"]["obstacle"] == quadrotor.ObstacleCostWeights().obstacle
    assert [sorted(s) for s in metadata["solutions"]] == [["left", "right"]] * 2
    for i, condition in enumerate(dataset.condition_ids):
        np.testing.assert_allclose(dataset.states[i][0], metadata["initial_states"][condition],
                                   atol=1e-12)
    assert len(metadata["timings"]["solve"]) == 2 and metadata["timings"]["total"] > 0


@pytest.mark.slow
def test_recorded_rollouts_replay_exactly_in_pybullet(dataset):
    environment = gym.make(ENV_ID)
    try:
        for i in (1, 2):
            observation, info = environment.reset(
                options={"initial_state": dataset.states[i][0]})
            np.testing.assert_array_equal(observation, dataset.observations[i][0])
            for t, action in enumerate(dataset.actions[i]):
                observation, reward, terminated, truncated, info = environment.step(action)
                np.testing.assert_array_equal(info["state"], dataset.states[i][t + 1])
                assert reward == dataset.rewards[i][t]
                if t + 1 < dataset.lengths[i]:
                    np.testing.assert_array_equal(observation, dataset.observations[i][t + 1])
            np.testing.assert_array_equal(observation, dataset.final_observations[i])
            assert (terminated, truncated) == (dataset.terminated[i], dataset.truncated[i])
            assert terminated and info["success"] and info["side"] == dataset.mode_labels[i]
    finally:
        environment.close()


@pytest.mark.slow
def test_executed_noise_follows_the_recorded_covariance(dataset):
    data = dataset.transitions()
    inside = np.abs(data["actions"]).max(axis=1) < 1.0  # clipped steps are not Gaussian
    assert inside.mean() > 0.95
    residual = (data["actions"] - data["action_means"])[inside]
    chol = np.linalg.cholesky(data["action_covariances"][inside])
    white = np.linalg.solve(chol, residual[..., None])[..., 0]
    assert white.shape[0] > 400
    np.testing.assert_allclose(white.mean(axis=0), 0.0, atol=0.15)
    np.testing.assert_allclose((white**2).mean(axis=0), 1.0, atol=0.15)
    assert np.sqrt(np.diagonal(data["action_covariances"], axis1=1, axis2=2)).mean() > 0.05


@pytest.mark.slow
def test_results_are_identical_for_any_worker_count(dataset):
    assert_same_datasets(dataset, quadrotor.collect_demonstrations(
        n_conditions=2, n_rollouts=2, seed=7, n_workers=2, progress=False))
    with ProcessPoolExecutor(max_workers=1) as executor:
        assert_same_datasets(dataset, quadrotor.collect_demonstrations(
            n_conditions=2, n_rollouts=2, seed=7, executor=executor, progress=False))


def test_worker_processes_come_from_the_watched_pool_and_a_given_executor_is_left_alone(
        monkeypatch):
    # The pool of n_workers must be snnpc.workers.process_pool, whose workers exit when this
    # process dies (tests/snnpc/test_workers.py); a user's executor is used as it is.
    made = []

    def fake_pool(max_workers: int) -> ThreadPoolExecutor:
        made.append(max_workers)
        return ThreadPoolExecutor(max_workers)

    def tasks(ids):
        return [SimpleNamespace(condition_id=i, env_id=ENV_ID, env_kwargs={}, x0=np.zeros(12),
                                seed=i) for i in ids]

    monkeypatch.setattr(demonstrations, "process_pool", fake_pool)
    monkeypatch.setattr(demonstrations, "_solve_condition",
                        lambda task: SimpleNamespace(controllers=[task.condition_id]))
    monkeypatch.setattr(demonstrations, "_fly", lambda flight: (flight.controllers, 0.0))
    solved, flights = demonstrations._run_tasks(tasks([0, 1, 2]), [range(0, 2), range(2, 3)],
                                                2, None, progress=False)
    assert [s.controllers for s in solved] == [[0], [1], [2]]
    assert flights == [([[0], [1]], 0.0), ([[2]], 0.0)]  # each group from its own conditions
    assert made == [2]
    with ThreadPoolExecutor(1) as executor:
        _, flights = demonstrations._run_tasks(tasks([0]), [range(0, 1)], 1, executor,
                                               progress=False)
        assert flights == [([[0]], 0.0)]
        assert executor.submit(abs, -1).result() == 1  # not shut down
    assert made == [2]


@pytest.mark.parametrize(("n", "parallel", "sizes"), [
    (15, 1, [15]), (15, 2, [8, 7]), (3, 8, [1, 1, 1]), (70, 1, [23, 24, 23]), (64, 2, [32, 32]),
])
def test_flight_groups_are_consecutive_and_at_most_a_vector_env_wide(n, parallel, sizes):
    groups = demonstrations._flight_groups(n, parallel)
    assert [len(group) for group in groups] == sizes
    assert [i for group in groups for i in group] == list(range(n))
    assert max(sizes) <= demonstrations.FLIGHT_GROUP


def test_lockstep_flights_are_the_single_env_rollouts_bit_for_bit(env, axis_solutions):
    """Vehicles flying several controllers in one vector env, against one single env each.

    Episodes of different lengths (a crash with the rotors off after a few dozen steps, a
    goal after about 130, the 300-step time limit of a 10-step controller that holds its last
    gains) make the vehicles start their next rollouts at different steps, each drawing on
    from its own generator; one vehicle has nothing to fly.
    """
    left, right = axis_solutions["left"].controller(), axis_solutions["right"].controller()
    short = gps.LinearGaussianController(left.K[:10], left.k[:10], left.covariance[:10])
    falling = gps.LinearGaussianController(np.zeros((5, 4, 12)), -np.ones((5, 4)),
                                           np.broadcast_to(1e-4 * np.eye(4), (5, 4, 4)))
    x0 = axis_solutions["left"].x0
    shifted = x0.copy()
    shifted[1] = 0.3
    starts = np.stack([x0, shifted, x0, shifted])
    plans = [[falling, left, right], [right, falling], [], [short, falling, left]]
    vector = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                          autoreset_mode="Disabled")
    try:
        flown = quadrotor.rollout_controllers(
            vector, starts, plans, [np.random.default_rng(seed) for seed in range(4)])
    finally:
        vector.close()
    assert [len(rollouts) for rollouts in flown] == [3, 2, 0, 3]
    ends = set()
    for i, (start, plan) in enumerate(zip(starts, plans, strict=True)):
        rng = np.random.default_rng(i)
        for controller, ours in zip(plan, flown[i], strict=True):
            single = quadrotor.rollout_controller(env, controller, start, rng)
            for name in (*STEP_ARRAYS, "final_observation"):
                np.testing.assert_array_equal(getattr(ours, name), getattr(single, name),
                                              err_msg=name)
            for name in ("terminated", "truncated", "success", "side", "crash_reason"):
                assert getattr(ours, name) == getattr(single, name), name
            ends.add("truncated" if ours.truncated else ours.crash_reason or "goal")
    assert ends == {"truncated", "ground", "goal"}  # the scenario did what it is for


def test_lockstep_flights_need_a_waiting_vector_env_of_the_right_width(axis_solutions):
    controller = axis_solutions["left"].controller()
    starts = np.stack([axis_solutions["left"].x0] * 2)
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    vector = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    try:
        with pytest.raises(ValueError, match="autoreset_mode='Disabled'"):
            quadrotor.rollout_controllers(vector, starts, [[controller]] * 2, rngs)
    finally:
        vector.close()
    vector = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                          autoreset_mode="Disabled")
    try:
        with pytest.raises(ValueError, match="for 2 vehicles"):
            quadrotor.rollout_controllers(vector, starts[:1], [[controller]] * 2, rngs)
        with pytest.raises(ValueError, match="for 2 vehicles"):
            quadrotor.rollout_controllers(vector, starts, [[controller]], rngs)
    finally:
        vector.close()


def test_the_sides_passed_are_the_datasets_modes():
    assert solver.SIDES == ("left", "right")
    assert solver.side_modes(["right", None, "left"]) == [1, -1, 0]


@pytest.mark.slow
def test_explicit_and_natural_side_plans():
    data = quadrotor.collect_demonstrations(n_conditions=2, n_rollouts=1, seed=7, progress=False,
                                      sides=["right", "natural"])
    solutions = data.metadata["solutions"]
    assert sorted(solutions[0]) == ["right"] and sorted(solutions[1]) == ["left", "right"]
    cheaper = min(solutions[1], key=lambda side: solutions[1][side]["cost"])
    assert data.metadata["planned_sides"] == ["right", cheaper]
    assert data.mode_labels == ("right", cheaper) and data.success.all()


@pytest.mark.slow
@pytest.mark.parametrize("action_mode", ["attitude", "velocity"])
def test_onboard_loop_demonstrations_pass_on_both_sides_and_replay(action_mode):
    data = quadrotor.collect_demonstrations(n_conditions=1, n_rollouts=2, seed=7, progress=False,
                                      action_mode=action_mode)
    assert data.success.all() and sorted(data.mode_labels) == ["left", "right"]
    environment = gym.make(ENV_ID, action_mode=action_mode)
    try:
        environment.reset(options={"initial_state": data.states[0][0]})
        for t, action in enumerate(data.actions[0]):
            _, _, terminated, _, info = environment.step(action)
            np.testing.assert_array_equal(info["state"], data.states[0][t + 1])
        assert terminated and info["success"]
    finally:
        environment.close()


@pytest.mark.slow
def test_summary(dataset):
    summary = quadrotor.demonstration_summary(dataset)
    assert summary["n_trajectories"] == 4 and summary["n_conditions"] == 2
    assert summary["crash_rate"] == 0.0 and summary["success_rate"] == 1.0
    assert summary["left_fraction"] == summary["right_fraction"] == 0.5
    assert summary["two_sided_conditions"] == 2 and summary["side_mismatches"] == 0
    assert 0 < summary["side_solve_time_mean"] <= summary["solve_time_mean"]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"sides": "sideways"}, "sides must be"),
    ({"sides": ["left"]}, "one of"),
    ({"n_workers": 0}, "n_workers"),
    ({"n_conditions": 2.5}, "n_conditions"),
    ({"seed": -1}, "seed"),
    ({"n_workers": 2, "executor": ProcessPoolExecutor}, "either"),
    ({"executor": 3}, "Executor"),
    ({"n_obstacles": 0}, "no obstacle"),
    ({"render_mode": "rgb_array"}, "render_mode must be None"),  # before any solve
    ({"env_id": "CartPole-v1"}, "need a QuadrotorObstacleEnv"),
])
def test_bad_collection_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        quadrotor.collect_demonstrations(**{"n_conditions": 2, "progress": False, **kwargs})


def test_an_env_id_without_a_vector_env_is_refused_before_any_solve():
    gym.register("QuadrotorNoVector-v0", entry_point="quadrotor_gym:QuadrotorObstacleEnv")
    try:
        with pytest.raises(ValueError, match="no vector_entry_point"):
            quadrotor.collect_demonstrations("QuadrotorNoVector-v0", n_conditions=2,
                                             progress=False)
    finally:
        del gym.registry["QuadrotorNoVector-v0"]


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="horizon"):
        quadrotor.DemoSettings(horizon=0)
    with pytest.raises(ValueError, match="temperature"):
        quadrotor.DemoSettings(temperature=0.0)
    with pytest.raises(ValueError, match="speed_ramp"):
        quadrotor.DemoSettings(speed_ramp=-1.0)


# ------------------------------------------------------------------------ guided policy search
class LinearPolicy:
    """A real supervised phase: least squares from observations (plus a bias) to the
    controller's mean actions."""

    def __init__(self) -> None:
        self.datasets = []

    def fit(self, data: gps.DemoDataset) -> np.ndarray:
        self.datasets.append(data)
        flat = data.transitions()
        inputs = np.hstack([flat["observations"], np.ones((flat["observations"].shape[0], 1))])
        return np.linalg.lstsq(inputs, flat["action_means"], rcond=None)[0]


@pytest.mark.slow
def test_one_gps_iteration_with_the_default_phase():
    learner = LinearPolicy()
    phase = quadrotor.DemonstrationPhase(n_conditions=1, n_rollouts=2, seed=2, progress=False)
    search = gps.GuidedPolicySearch(learner.fit, phase)
    result = search.run()
    assert len(result.datasets) == len(result.policies) == 1
    assert learner.datasets == [result.datasets[0]] and len(result.datasets[0]) == 2
    assert result.policy.shape == (51, 4)
    assert set(result.timings[0]) == {"trajectory", "supervised"}


class ReplayingPhase:
    """A policy-aware trajectory phase over recorded demonstrations (records its calls)."""

    policy_aware = True

    def __init__(self, data: gps.DemoDataset) -> None:
        self.data, self.calls = data, []

    def __call__(self, iteration, policy):
        self.calls.append((iteration, policy))
        return self.data.subset([iteration % len(self.data)])


@pytest.mark.slow
def test_iterations_pass_each_policy_to_the_next_trajectory_phase(dataset):
    phase = ReplayingPhase(dataset)
    result = gps.GuidedPolicySearch(LinearPolicy().fit, trajectory_phase=phase,
                                    n_iterations=3).run()
    assert [iteration for iteration, _ in phase.calls] == [0, 1, 2]
    assert phase.calls[0][1] is None
    assert phase.calls[1][1] is result.policies[0] and phase.calls[2][1] is result.policies[1]
    assert result.policy is result.policies[2]
    with pytest.raises(ValueError, match="policy-aware"):
        gps.GuidedPolicySearch(LinearPolicy().fit, quadrotor.DemonstrationPhase(), n_iterations=2)
    with pytest.raises(ValueError, match="supervised must be callable"):
        gps.GuidedPolicySearch(None, phase)
    with pytest.raises(TypeError, match="DemoDataset"):
        gps.GuidedPolicySearch(LinearPolicy().fit, trajectory_phase=lambda i, p: None).run()


# ------------------------------------------------------------------------------------- CLI
@pytest.mark.slow
def test_cli_records_the_action_mode_and_start_spread(tmp_path):
    out = tmp_path / "demos.npz"
    assert main(["demos", "--conditions", "1", "--rollouts", "1", "--action-mode", "velocity",
                 "--start-offset", "0.05", "--out", str(out)]) == 0
    dataset = gps.DemoDataset.load(out)
    assert dataset.metadata["env_kwargs"]["action_mode"] == "velocity"
    assert abs(dataset.states[0][0][1]) <= 0.05 and dataset.success.all()


@pytest.mark.slow
def test_cli_saves_dataset_and_plot_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "demos" / "run.npz"
    arguments = ["demos", "--conditions", "1", "--rollouts", "2", "--seed", "5", "--out", str(out)]
    assert main(arguments) == 0
    printed = capsys.readouterr().out
    assert "crash rate:   0.0%" in printed and "side balance" in printed
    plot = out.with_suffix(".png")
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = gps.DemoDataset.load(out)
    assert len(loaded) == 2 and set(loaded.mode_labels) == {"left", "right"} and loaded.has_outcomes
    assert loaded.metadata["seed"] == 5 and loaded.metadata["env_kwargs"] == {
        "obs_mode": "full", "action_mode": "rotor", "start_offset": 0.3}

    content = out.read_bytes()
    assert main(arguments) == 1
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == content

    assert main([*arguments, "--force", "--obs-mode", "laser"]) == 0
    reloaded = gps.DemoDataset.load(out)
    assert reloaded.obs_dim == 40
    for a, b in zip(reloaded.observations, loaded.observations, strict=True):
        np.testing.assert_array_equal(a, b[:, :40])  # the same flights, laser part only
    assert main(["demos", "--out", str(tmp_path / "x.png"), "--conditions", "1"]) == 2
