"""`snnpc reproduce --quick` end to end: output structure, resume, refusal to overwrite."""

import json

import numpy as np
import pytest

import gps
from snnpc.cli import main

METHODS = ["MLP", "SNN(1)", "SNN(3)", "MDN", "RSNN"]
REQUIRED = ["crash_rate", "left_rate", "right_rate", "success_rate", "side_entropy",
            "oscillation", "n_rollouts"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One ``snnpc reproduce --quick`` run (several seconds): the tests that use it are slow."""
    out = tmp_path_factory.mktemp("runs") / "quick"
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    return out


@pytest.mark.slow
def test_outputs_exist(run):
    for name in ["settings.json", "demos.npz", "results.json", "table1.md", "trajectories.png",
                 "training_curves.png"]:
        assert (run / name).stat().st_size > 0, name
    for method in METHODS:
        assert (run / "models" / "seed0" / f"{method}.pt").exists()
        assert (run / "evaluation" / "seed0" / f"{method}.json").exists()
    assert not list(run.rglob("*.tmp"))


@pytest.mark.slow
def test_every_model_of_a_run_loads_with_its_env_and_refuses_another(run):
    import gymnasium as gym
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.policies import BasePolicy

    from snnpc.policy_files import PolicyEnvError, load_policy

    for method in METHODS:
        path = run / "models" / "seed0" / f"{method}.pt"
        policy, env_id, env_kwargs = load_policy(path)
        assert env_id == "QuadrotorObstacle-v0"
        env = gym.make(env_id, **env_kwargs)
        assert load_policy(path, env=env)[0].__class__ is policy.__class__
        if isinstance(policy, BasePolicy):  # SB3's own evaluation flies it (not the bare MDN)
            mean, _ = evaluate_policy(policy, env, n_eval_episodes=1)
            assert np.isfinite(mean)
        env.close()
        other = gym.make(env_id, **{**env_kwargs, "action_mode": "velocity"})
        with pytest.raises(PolicyEnvError, match="action_mode='velocity'"):
            load_policy(path, env=other)
        other.close()
        laser = gym.make(env_id, **{**env_kwargs, "obs_mode": "laser"})
        with pytest.raises(PolicyEnvError, match="obs_mode='laser'"):
            load_policy(path, env=laser)
        laser.close()


@pytest.mark.slow
def test_the_example_evaluates_a_runs_model(run):
    # The documented line: python examples/evaluate_policy.py --policy <run>/models/...
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "examples" / "evaluate_policy.py"
    for method in ("SNN(3)", "MDN", "RSNN"):
        out = subprocess.run([sys.executable, str(script), "--policy",
                              str(run / "models" / "seed0" / f"{method}.pt"), "--rollouts", "2"],
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-2000:]
        assert "crash_rate" in out.stdout


@pytest.mark.slow
def test_a_quick_runs_table_says_its_rates_mean_nothing(run):
    from snnpc.settings import Settings

    assert "smoke run" in (run / "table1.md").read_text()
    assert Settings.is_quick(json.loads((run / "settings.json").read_text()))
    assert not Settings.is_quick(Settings().to_dict())


@pytest.mark.slow
def test_results_schema(run):
    results = json.loads((run / "results.json").read_text())
    assert set(results["methods"]) == set(METHODS)
    for method, row in results["methods"].items():
        for key in REQUIRED:
            assert key in row, (method, key)
        assert row["n_rollouts"] == results["settings"]["test_rollouts"]
        for key in ["crash_rate", "left_rate", "right_rate", "success_rate"]:
            assert 0.0 <= row[key] <= 1.0
        assert row["crash_rate"] + row["success_rate"] <= 1.0 + 1e-12
        assert row["crash_rate"] + row["left_rate"] + row["right_rate"] <= 1.0 + 1e-12
    assert results["settings"]["seed"] == 0
    assert {"torch", "gymnasium", "stable-baselines3", "pybullet"} <= set(results["versions"])
    assert results["demonstrations"]["n_trajectories"] == 4
    table = (run / "table1.md").read_text()
    for method in METHODS:
        assert f"| {method} |" in table
    assert "paper %crash" in table


@pytest.mark.slow
def test_rerun_resumes_without_recomputing(run, capsys):
    stamps = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.suffix in {".pt", ".npz"}}
    rollouts = (run / "evaluation" / "seed0" / "MLP.json").read_text()
    assert main(["reproduce", "--quick", "--out", str(run), "--no-progress"]) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert (run / "evaluation" / "seed0" / "MLP.json").read_text() == rollouts


@pytest.mark.slow
def test_other_settings_are_refused(run, capsys):
    assert main(["reproduce", "--quick", "--seed", "5", "--out", str(run), "--no-progress"]) == 2
    assert "other settings (seed)" in capsys.readouterr().err
    assert json.loads((run / "settings.json").read_text())["seed"] == 0


@pytest.mark.slow
def test_a_run_from_before_the_fan_out_and_schedule_existed_resumes_only_as_it_ran(tmp_path,
                                                                                   capsys):
    out = tmp_path / "old"
    old = ["reproduce", "--quick", "--lr-schedule", "constant", "--fan-out-std", "none",
           "--out", str(out), "--no-progress"]
    assert main(old) == 0
    settings = json.loads((out / "settings.json").read_text())
    assert (settings["lr_schedule"], settings["fan_out_std"]) == ("constant", None)
    del settings["lr_schedule"], settings["fan_out_std"]  # as written before they existed
    (out / "settings.json").write_text(json.dumps(settings))
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.suffix in {".pt", ".npz"}}
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 2
    assert "other settings (fan_out_std, lr_schedule)" in capsys.readouterr().err
    assert main(old) == 0  # resumed: nothing recomputed, and the settings recorded again
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    recorded = json.loads((out / "settings.json").read_text())
    assert (recorded["lr_schedule"], recorded["fan_out_std"]) == ("constant", None)


def test_a_bad_fan_out_std_is_refused_by_argparse(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["reproduce", "--quick", "--fan-out-std", "0", "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    assert "a number > 0 or none, got '0'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(("option", "message"), [
    (["--test-rollouts", "0"], "test_rollouts must be >= 1"),
    (["--seed", "-1"], "seed must be >= 0"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--start-offset", "-0.1"], "start_offset must be a finite number >= 0"),
])
def test_bad_option_is_a_clear_error_and_writes_nothing(tmp_path, capsys, option, message):
    out = tmp_path / "x"
    assert main(["reproduce", "--quick", *option, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_evaluation_does_not_depend_on_the_worker_count(run):
    from snnpc import pipeline
    from snnpc.stages import evaluation, training

    settings = pipeline.Settings.quick(test_rollouts=evaluation.EVALUATION_BATCH + 3)
    seeds = pipeline.Seeds.from_settings(settings)
    states = evaluation.test_conditions(settings, seeds)
    for name, draws in (("MLP", "step"), ("SNN(3)", "step"), ("SNN(3)", "episode"),
                        ("RSNN", "step")):
        model = training.load_model(name, run / "models" / "seed0" / f"{name}.pt")
        results = [
            [r.to_dict() for r in evaluation.evaluate(
                settings, evaluation.make_actor(model, seed=7, snn_draws=draws), states,
                workers=w)]
            for w in (1, 2)
        ]
        assert results[0] == results[1], (name, draws)
        assert [r["condition"] for r in results[0]] == list(range(settings.test_rollouts))


@pytest.mark.slow
def test_paper_observation_with_velocity_set_points_runs_end_to_end(tmp_path):
    out = tmp_path / "laser"
    assert main(["reproduce", "--quick", "--obs-mode", "laser", "--action-mode", "velocity",
                 "--start-offset", "0.1", "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["obs_mode"] == "laser"
    assert results["settings"]["action_mode"] == "velocity"
    assert results["demonstrations"]["crash_rate"] == 0.0
    dataset = gps.DemoDataset.load(out / "demos.npz")
    assert dataset.metadata["env_kwargs"] == {"obs_mode": "laser", "action_mode": "velocity",
                                              "start_offset": 0.1}
    assert max(abs(states[0][1]) for states in dataset.states) <= 0.1
    assert ("Observation `laser`, action mode `velocity`, starts within +-0.1 m"
            in (out / "table1.md").read_text())


@pytest.mark.parametrize(("overrides", "message"), [
    ({"action_mode": "rates"}, "unknown action_mode 'rates'"),
    ({"start_offset": float("nan")}, "start_offset must be a finite number >= 0"),
    ({"rsnn_persistence": -1.0}, "rsnn_persistence must be a finite number >= 0"),
    ({"rsnn_persistence": float("inf")}, "rsnn_persistence must be a finite number >= 0"),
])
def test_bad_settings_are_named(overrides, message):
    from snnpc.settings import Settings

    with pytest.raises(ValueError, match=message):
        Settings(**overrides)


@pytest.mark.slow
def test_every_snn_checkpoint_samples_with_the_std_of_the_demonstrations(run):
    # With precisions the SNN's std is not in the objective: every checkpoint, the early one
    # included, gets the std set from the demonstrations' covariances times the precision
    # scale that EM fitted (the square root of their mean diagonal), not its value at copying.
    import numpy as np

    from snn_policy import SNNPolicy

    dataset = gps.DemoDataset.load(run / "demos.npz")
    scale = json.loads((run / "models" / "seed0" / "histories.json").read_text())["SNN"][
        "precision_scale"]
    precisions = dataset.transitions()["action_precisions"] * scale
    expected = np.sqrt(np.diagonal(np.linalg.inv(precisions), axis1=1, axis2=2).mean(axis=0))
    for name in ("SNN(1)", "SNN(3)"):
        policy = SNNPolicy.load(str(run / "models" / "seed0" / f"{name}.pt"), device="cpu")
        # float32 training data against float64 here: 1e-4 relative.
        np.testing.assert_allclose(policy.snn.log_std.exp().detach().numpy(), expected,
                                   rtol=1e-4, err_msg=name)
