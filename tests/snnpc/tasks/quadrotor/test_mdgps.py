"""Mirror-descent GPS on the quadrotor: the component-following policy on a two-mode policy, the
local controllers (re-solved exactly as the demonstrations', saved as arrays), the sampler
(T-step samples from the env, replayed bit for bit), bad input, and ``snnpc reproduce --quick
--gps-iterations 2`` end to end: its per-iteration records and plot, a resume that recomputes
nothing, and ``--gps-iterations 1`` giving exactly the run without the flag."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

import gps
from snn_policy import MDN, SNN, EMTrainer, SNNPolicy
from snnpc.cli import main
from snnpc.settings import Settings
from snnpc.tasks import quadrotor
from snnpc.tasks.quadrotor import mdgps_adapters

A = np.array([0.6, -0.3])  # the two modes are +A and -A
STD = 0.2


def two_mode_mdn(weight_of_plus: float) -> MDN:
    """An MDN whose two components are N(+A, STD^2) and N(-A, STD^2) at every observation,
    with weights (weight_of_plus, 1 - weight_of_plus)."""
    mdn = MDN(3, 2, (4,), 2)
    with torch.no_grad():
        for layer in (mdn.logits, mdn.means, mdn.log_stds):
            layer.weight.zero_()
        mdn.means.bias.copy_(torch.tensor([*A, *-A]))
        mdn.logits.bias.copy_(torch.log(torch.tensor([weight_of_plus, 1 - weight_of_plus])))
        mdn.log_stds.bias.fill_(np.log(STD))
    return mdn.eval()


@pytest.mark.parametrize("sign, expected", [(1.0, 0), (-1.0, 1)])
def test_the_followed_component_is_the_one_the_actions_take(sign, expected):
    # Each step's weights favour -A (0.3 / 0.7) and the mixture's mean, 0.3 A - 0.7 A, lies
    # between the modes; the actions, near sign * A, decide along the trajectory.
    rng = np.random.default_rng(0)
    observations = rng.standard_normal((3, 20, 3))
    actions = sign * A + 0.5 * STD * rng.standard_normal((3, 20, 2))
    policy = quadrotor.ComponentFollowingPolicy(quadrotor.policy_mixture(two_mode_mdn(0.3)))
    means, covariances = policy.prob(observations, actions)
    assert policy.chosen == [expected]
    np.testing.assert_allclose(means, np.broadcast_to(sign * A, means.shape), atol=1e-6)
    np.testing.assert_allclose(covariances, np.broadcast_to(STD**2 * np.eye(2),
                                                            covariances.shape), rtol=1e-5)
    _, log_posterior, _, _ = policy.follow(observations, actions)
    assert np.exp(log_posterior[expected]) > 1 - 1e-9
    np.testing.assert_allclose(np.exp(log_posterior).sum(), 1.0)


def test_without_actions_the_policy_asks_its_lookup_and_says_when_it_has_none():
    observations = np.zeros((2, 5, 3))
    actions = np.broadcast_to(-A, (2, 5, 2))
    mixture = quadrotor.policy_mixture(two_mode_mdn(0.9))
    policy = quadrotor.ComponentFollowingPolicy(mixture, lambda o: actions)
    policy.prob(observations)
    assert policy.chosen == [1]
    with pytest.raises(ValueError, match="needs the samples' actions"):
        quadrotor.ComponentFollowingPolicy(mixture).prob(observations)
    with pytest.raises(ValueError, match=r"need observations \(N, T, obs_dim\)"):
        quadrotor.ComponentFollowingPolicy(mixture).prob(observations, actions[0])


def test_an_snn_policy_is_read_through_its_features_extractor():
    torch.manual_seed(0)
    policy = SNNPolicy(spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)), ConstantSchedule(0.0),
                       hidden_sizes=(8, 6), stochastic_sizes=(2, 0)).eval()
    policy.pi_features_extractor.normalizer.set_statistics(torch.full((3,), 0.5),
                                                           torch.full((3,), 2.0))
    rng = np.random.default_rng(1)
    observations = rng.standard_normal((2, 4, 3))
    actions = rng.standard_normal((2, 4, 2))
    follower = quadrotor.ComponentFollowingPolicy(quadrotor.policy_mixture(policy))
    means, covariances = follower.prob(observations, actions)
    with torch.no_grad():
        flat = torch.as_tensor(observations.reshape(8, 3), dtype=torch.float32)
        features = policy.mlp_extractor.forward_actor(policy.extract_features(
            flat, policy.pi_features_extractor))
        _, component_means, stds = policy.snn.mixture(features)
    k = follower.chosen[0]
    assert 0 <= k < 4  # 2 Bernoulli units
    np.testing.assert_allclose(means.reshape(8, 2), component_means[:, k].numpy(), rtol=1e-6)
    np.testing.assert_allclose(np.diagonal(covariances, axis1=2, axis2=3).reshape(8, 2),
                               stds[:, k].numpy() ** 2, rtol=1e-5)
    with pytest.raises(TypeError, match="need an SNNPolicy or a ConditionalGaussianMixture"):
        quadrotor.policy_mixture(torch.nn.Linear(3, 2))
    full = SNN(3, 2, (4,), (1,), output_covariance="full")
    with pytest.raises(ValueError, match="output_covariance='full'"):
        quadrotor.policy_mixture(full)
    with pytest.raises(ValueError, match="output_covariance='full'"):
        mdgps_adapters.HeldConfiguration.of(full)


# -- controllers and samples in the env --------------------------------------------------------


@pytest.fixture(scope="module")
def demos():
    """Two conditions, both sides (about 2 s): the tests that use it are slow."""
    return quadrotor.collect_demonstrations(n_conditions=2, n_rollouts=2, seed=3, progress=False)


@pytest.fixture(scope="module")
def local(demos):
    return quadrotor.LocalControllers.solve(demos)


@pytest.mark.slow
def test_the_local_controllers_are_the_demonstrations_and_keep_both_sides(demos, local):
    assert local.sides == ("left", "right", "left", "right")
    np.testing.assert_array_equal(local.condition_ids, [0, 0, 1, 1])
    planned = demos.metadata["planned_sides"]
    for i, condition in enumerate(demos.condition_ids):
        index = 2 * condition + ("left", "right").index(planned[i])
        controller = local.controllers[index]
        X = demos.states[i][:-1]
        steps = np.minimum(np.arange(len(X)), controller.horizon - 1)
        means = np.einsum("tmn,tn->tm", controller.K[steps], X) + controller.k[steps]
        np.testing.assert_allclose(means, demos.action_means[i], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(local.initial_states[index], X[0])


@pytest.mark.slow
def test_local_controllers_round_trip_as_arrays(local, tmp_path):
    path = tmp_path / "controllers.npz"
    local.save(path)
    loaded = quadrotor.LocalControllers.load(path)
    assert loaded.matches(local, rtol=0, atol=0) and loaded.sides == local.sides
    for a, b in zip(loaded.controllers, local.controllers, strict=True):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.covariance, b.covariance)
    np.savez(path, K=np.zeros(1))
    with pytest.raises(ValueError, match="is not a LocalControllers file"):
        quadrotor.LocalControllers.load(path)


@pytest.mark.slow
def test_samples_are_the_env_episodes_continued_to_the_horizon_and_replay_exactly(demos, local):
    env_kwargs = demos.metadata["env_kwargs"]
    sampler = quadrotor.QuadrotorSampler(local, 2, demos.metadata["env_id"], **env_kwargs)
    seed = np.random.SeedSequence(11, spawn_key=(4,))
    try:
        sampler.begin(seed)
        samples = sampler(1, local.controllers[1])
        T = local.horizon
        assert samples.states.shape == (2, T + 1, 12) and samples.actions.shape == (2, T, 4)
        # The first sample's episode is rollout_controller's with the same draws.
        env = gym.make(demos.metadata["env_id"], **env_kwargs)
        rng = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(4, 1)))
        episode = quadrotor.rollout_controller(env, local.controllers[1],
                                               local.initial_states[1], rng)
        env.close()
        outcome = sampler.outcomes[1][0]
        assert outcome.length == min(len(episode.actions), T) < T  # it reached the goal
        assert (outcome.side, outcome.success) == (episode.side, episode.success) == (
            "right", True)
        np.testing.assert_array_equal(samples.states[0, :outcome.length + 1],
                                      episode.states[:outcome.length + 1])
        np.testing.assert_array_equal(samples.observations[0, :outcome.length],
                                      episode.observations)
        assert samples.states[0, -1, 0] > samples.states[0, outcome.length, 0]  # flew on
        assert sampler.actions_for(samples.observations) is samples.actions
        assert sampler.actions_for(samples.observations.copy()) is samples.actions
        with pytest.raises(ValueError, match="none of this iteration's samples"):
            sampler.actions_for(samples.observations[:1])
        phase = quadrotor.mdgps_phase(local, sampler, quadrotor.demo_settings(demos),
                                      kl_step=0.2)
        output = phase(0, None)  # iteration 0: every controller, targets unchanged
        saved = sampler.dataset(output.dataset, {"iteration": 1})
        assert len(saved) == 8 and saved.metadata["controllers"] == [0, 0, 1, 1, 2, 2, 3, 3]
        np.testing.assert_array_equal(saved.condition_ids, [0, 0, 0, 0, 1, 1, 1, 1])
        assert saved.mode_labels == ("left",) * 2 + ("right",) * 2 + ("left",) * 2 + (
            "right",) * 2
        cut = quadrotor.episode_targets(saved)
        np.testing.assert_array_equal(cut.lengths, saved.metadata["episode_lengths"])
        sampler.begin(seed, replay=saved)
        replayed = sampler(1, local.controllers[1])
        np.testing.assert_array_equal(replayed.states, samples.states)
        np.testing.assert_array_equal(replayed.observations, samples.observations)
        assert sampler.outcomes[1][0] == outcome
    finally:
        sampler.close()


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("option", "message"), [
    (["--gps-iterations", "0"], "gps_iterations must be an integer >= 1, got 0"),
    (["--gps-kl-step", "0"], "gps_kl_step must be a positive finite number"),
    (["--gps-kl-step", "-0.5"], "gps_kl_step must be a positive finite number"),
    (["--gps-samples", "1"], "gps_samples must be an integer >= 2"),
    (["--gps-iterations", "2", "--methods", "MLP", "--gps-methods", "SNN"],
     "gps_iterations > 1 guides the SNN of gps_methods"),
])
def test_bad_gps_options_are_clear_errors_and_write_nothing(tmp_path, capsys, option, message):
    out = tmp_path / "x"
    assert main(["reproduce", "--quick", *option, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("overrides", [{"gps_kl_step": float("nan")},
                                       {"gps_kl_step": float("inf")},
                                       {"gps_iterations": True}, {"gps_iterations": 1.5}])
def test_bad_gps_settings_are_named(overrides):
    with pytest.raises(ValueError, match=next(iter(overrides))):
        Settings(**overrides)


def test_the_glue_refuses_what_cannot_work():
    controller = gps.LinearGaussianController(np.zeros((3, 4, 12)), np.zeros((3, 4)),
                                              np.broadcast_to(np.eye(4), (3, 4, 4)).copy())
    local = quadrotor.LocalControllers((controller,), [0], ["left"], np.zeros((1, 12)))
    with pytest.raises(ValueError, match="n_samples must be an integer >= 2"):
        quadrotor.QuadrotorSampler(local, 1)
    sampler = quadrotor.QuadrotorSampler(local, 2)
    try:
        with pytest.raises(ValueError, match="kl_step must be a positive finite number"):
            quadrotor.mdgps_phase(local, sampler, quadrotor.DemoSettings(horizon=3), kl_step=0)
        with pytest.raises(RuntimeError, match=r"call begin\(seed\) before sampling"):
            sampler(0, controller)
    finally:
        sampler.close()
    with pytest.raises(ValueError, match="sides must be 'left' or 'right'"):
        quadrotor.LocalControllers((controller,), [0], ["up"], np.zeros((1, 12)))
    with pytest.raises(ValueError, match="annealing=None and init_output=False"):
        quadrotor.s_step(None, None, EMTrainer(), epochs=1)



def test_the_covariance_floor_is_the_least_upper_bound_of_both():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 5, 4, 4))
    covariances = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(4)
    floors = b @ np.swapaxes(b, 1, 2) + 0.1 * np.eye(4)
    floored = quadrotor.mdgps.covariance_floor(covariances, floors)
    for bound in (covariances, floors):
        assert np.linalg.eigvalsh(floored - bound).min() > -1e-9
    assert np.allclose(quadrotor.mdgps.covariance_floor(0.1 * floors, floors), floors)
    assert np.allclose(quadrotor.mdgps.covariance_floor(3 * floors, floors), 3 * floors)


def test_floored_targets_take_each_controllers_demonstration_covariance():
    floor = np.broadcast_to(np.diag([1.0, 2.0, 3.0, 4.0]), (3, 4, 4)).copy()
    controller = gps.LinearGaussianController(np.zeros((3, 4, 12)), np.zeros((3, 4)), floor)
    local = quadrotor.LocalControllers((controller,), [0], ["left"], np.zeros((1, 12)))
    samples = gps.DemoDataset(observations=[np.zeros((3, 5))], actions=[np.zeros((3, 4))],
                              action_means=[np.ones((3, 4))],
                              action_covariances=[0.01 * floor], states=[np.zeros((4, 12))],
                              condition_ids=[0], success=[True], metadata={"controllers": [0]})
    floored = quadrotor.mdgps.floor_target_covariances(samples, local)
    assert np.allclose(floored.action_covariances[0], floor)
    assert np.array_equal(floored.action_means[0], samples.action_means[0])
    with pytest.raises(ValueError, match="controllers"):
        quadrotor.mdgps.floor_target_covariances(
            gps.DemoDataset.concatenate([samples], metadata={}), local)


@pytest.mark.parametrize("overrides", [{"gps_target_covariances": "policy"},
                                       {"gps_train_on": "oldest"}, {"gps_epochs": 0},
                                       {"gps_fitted_scale": 1}])
def test_bad_s_step_settings_are_named(overrides):
    with pytest.raises(ValueError, match=next(iter(overrides))):
        Settings(**overrides)

# -- end to end --------------------------------------------------------------------------------


def quick(out, *options):
    assert main(["reproduce", "--quick", "--no-progress", "--out", str(out), *options]) == 0
    return json.loads((out / "results.json").read_text())


GUIDED = ("--gps-iterations", "2", "--gps-methods", "SNN", "--gps-sampling", "controllers")


@pytest.fixture(scope="module")
def iterated(tmp_path_factory):
    """``--quick --gps-iterations 2``, the SNN guided from its local controllers' samples.

    About 10 s: the tests that use it are slow. The policy-sampling default and the other
    policy kinds are tested in ``tests/snnpc/test_mdgps_pipeline.py``.
    """
    out = tmp_path_factory.mktemp("runs") / "gps2"
    quick(out, *GUIDED)
    return out


@pytest.mark.slow
def test_two_iterations_record_each_iteration_and_plot_them(iterated):
    results = json.loads((iterated / "results.json").read_text())
    rows = results["gps"]["iterations"]
    assert [row["iteration"] for row in rows] == [1, 2]
    assert [row["method"] for row in rows] == ["SNN(3)", "SNN(3) it2"]
    assert rows[0]["kl"] is None and rows[0]["crash_rate"] == 0.0  # the demonstrations
    second = rows[1]
    for key in ("cost", "crash_rate", "kl", "kl_bound", "eta", "step_multiplier",
                "policy_crash_rate"):
        assert np.isfinite(second[key]), key
    assert second["step_multiplier"] == 1.0 and second["kl_bound"] == pytest.approx(0.2 * 150)
    assert 0 < second["kl"] <= second["kl_bound"]
    assert "components" not in second  # per controller: in the seeds' records only
    per_seed = results["gps"]["per_seed"][0][1]
    assert len(per_seed["components"]) == len(per_seed["kls"]) == 4 == len(
        results["gps"]["controllers"]["sides"])
    assert set(results["methods"]) == {"MLP", "SNN(1)", "SNN(3)", "SNN(3) it2", "MDN", "RSNN"}
    assert results["methods"]["SNN(3) it2"]["n_rollouts"] == 4
    table = (iterated / "table1.md").read_text()
    rows_of_table1 = [line.split(" | ")[0][2:] for line in table.split("## Guided")[0].splitlines()
                      if line.startswith("| ") and not line.startswith("| method")]
    assert rows_of_table1 == ["MLP", "SNN(1)", "SNN(3)", "SNN(3) it2", "MDN", "RSNN"]
    assert "## Guided policy search, per iteration" in table
    assert (iterated / "gps_iterations.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    folder = iterated / "gps" / "seed0" / "it2" / "SNN"
    for name in ("samples.npz", "controllers.npz", "policy.pt", "history.json", "record.json",
                 "evaluation.json"):
        assert (folder / name).stat().st_size > 0, name
    samples = gps.DemoDataset.load(folder / "samples.npz")
    assert len(samples) == 4 * 5 and set(samples.lengths) == {150}
    assert json.loads((folder / "record.json").read_text())["kl"] == second["kl"]
    assert quadrotor.LocalControllers.load(folder / "controllers.npz").horizon == 150
    assert not list(iterated.rglob("*.tmp"))


@pytest.mark.slow
def test_a_rerun_reuses_every_cached_iteration(iterated):
    cached = {p: p.stat().st_mtime_ns for p in iterated.rglob("*")
              if p.is_file() and p.name not in ("results.json", "table1.md")
              and p.suffix != ".png"}
    before = json.loads((iterated / "results.json").read_text())
    after = quick(iterated, *GUIDED)
    now = {p for p in iterated.rglob("*") if p.is_file()}
    assert {p: p.stat().st_mtime_ns for p in cached} == cached  # nothing rewritten
    assert now - set(cached) == {iterated / name for name in (
        "results.json", "table1.md", "trajectories.png", "training_curves.png",
        "gps_iterations.png")}
    assert after["methods"] == before["methods"]
    for old, new in zip(before["gps"]["per_seed"][0], after["gps"]["per_seed"][0], strict=True):
        assert old == new


@pytest.mark.slow
def test_one_iteration_is_the_run_without_the_flag(tmp_path, iterated):
    plain = quick(tmp_path / "plain")
    flagged = quick(tmp_path / "one", "--gps-iterations", "1")
    assert flagged["methods"] == plain["methods"] and "gps" not in flagged
    assert flagged["settings"] == plain["settings"] and plain["settings"]["gps_iterations"] == 1
    for name in ("MLP", "SNN(3)", "RSNN"):
        path = f"evaluation/seed0/{name}.json"
        assert (tmp_path / "one" / path).read_text() == (tmp_path / "plain" / path).read_text()
    assert not (tmp_path / "one" / "gps").exists()
    assert not (tmp_path / "one" / "gps_iterations.png").exists()
    # The first iteration of the two-iteration run is this run too.
    first = json.loads((iterated / "results.json").read_text())["methods"]
    assert {name: row for name, row in first.items() if " it" not in name} == plain["methods"]


@pytest.mark.slow
def test_the_collection_keeps_the_controllers_that_solving_again_gives(demos, local):
    kept_demos, kept = quadrotor.collect_demonstrations_and_controllers(
        n_conditions=2, n_rollouts=2, seed=3, progress=False)
    for a, b in zip(kept_demos.actions, demos.actions, strict=True):
        np.testing.assert_array_equal(a, b)
    assert kept.sides == local.sides
    np.testing.assert_array_equal(kept.condition_ids, local.condition_ids)
    np.testing.assert_array_equal(kept.initial_states, local.initial_states)
    # iLQG is deterministic: the kept controllers are those a second solve gives, bit for bit.
    for a, b in zip(kept.controllers, local.controllers, strict=True):
        for name in ("K", "k", "covariance"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_the_kept_controllers_follow_each_conditions_plan():
    # "both" keeps both sides even when one rollout flies only the first; "natural" and a named
    # side keep the side planned, as LocalControllers.solve does.
    demos, kept = quadrotor.collect_demonstrations_and_controllers(
        n_conditions=3, n_rollouts=1, seed=5, progress=False, sides=["both", "natural", "right"])
    again = quadrotor.LocalControllers.solve(demos)
    assert kept.sides == again.sides and kept.sides[:2] == ("left", "right")
    assert kept.sides[-1] == "right" and len(kept) == 4
    np.testing.assert_array_equal(kept.condition_ids, again.condition_ids)
    for a, b in zip(kept.controllers, again.controllers, strict=True):
        np.testing.assert_array_equal(a.K, b.K)
