"""The example scripts run end to end in their quick modes, and what they save loads back."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import quadrotor_gym  # noqa: F401  # registers the env

pytestmark = pytest.mark.slow

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script: str, *args: str | Path, cwd: Path) -> str:
    """Run ``examples/<script>`` with ``args`` in a fresh interpreter; its stdout."""
    result = subprocess.run([sys.executable, str(EXAMPLES / script), *map(str, args)],
                            cwd=cwd, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{script} failed:\n{result.stderr[-3000:]}"
    return result.stdout


def test_ppo_on_the_twin_saves_a_model_and_the_normalization_it_needs(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    out = tmp_path / "twin"
    stdout = run("ppo_analytic_twin.py", "--quick", "--eval-episodes", "1", "--out", out,
                 cwd=tmp_path)
    assert "24576 env steps" in stdout and "PyBullet, 1 flights, sampled actions" in stdout
    for name in ("learning_curve.png", "learning_curve.csv", "ppo_snn_twin.zip",
                 "vecnormalize.pkl"):
        assert (out / name).stat().st_size > 0
    # Flown as the example's docstring says: the saved statistics scale PyBullet observations.
    venv = DummyVecEnv([lambda: gym.make("QuadrotorObstacle-v0", action_mode="velocity")])
    norm = VecNormalize.load(str(out / "vecnormalize.pkl"), venv)
    assert not norm.training
    obs = venv.reset()
    scaled = norm.normalize_obs(obs)
    assert scaled.shape == obs.shape and not np.allclose(scaled, obs)
    model = PPO.load(out / "ppo_snn_twin.zip", device="cpu")
    action, _ = model.predict(scaled[0], deterministic=False)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
    venv.close()


def test_demonstrations_to_em_to_evaluation_to_ppo_with_held_draws(tmp_path):
    demos = tmp_path / "demos.npz"
    stdout = run("collect_demonstrations.py", "--out", demos, "--conditions", "2", "--rollouts",
                 "2", cwd=tmp_path)
    assert "passed left" in stdout and "passed right" in stdout  # both modes from one state
    assert demos.exists() and demos.with_suffix(".png").exists()
    run("train_snn_policy.py", "--demos", demos, "--epochs", "2", "--out", tmp_path / "policies",
        cwd=tmp_path)
    policy = tmp_path / "policies" / "snn_policy.pt"
    for draws in ("step", "episode"):
        stdout = run("evaluate_policy.py", "--policy", policy, "--rollouts", "4", "--draws",
                     draws, cwd=tmp_path)
        assert "crash_rate" in stdout and "side entropy" in stdout
    stdout = run("finetune_ppo.py", "--policy", policy, "--steps", "2048", "--draws", "episode",
                 "--out", tmp_path / "ft", cwd=tmp_path)
    assert "one test flight" in stdout
    assert (tmp_path / "ft.zip").exists() and (tmp_path / "ft_policy.pt").exists()
    # Nothing is overwritten without being asked, and a mistyped file is named, not replaced
    # by a default collection.
    saved = {p: p.read_bytes() for p in (tmp_path / "ft.zip", policy)}
    refused = fails("finetune_ppo.py", "--policy", policy, "--out", tmp_path / "ft",
                    cwd=tmp_path)
    assert "ft.zip" in refused and "--overwrite" in refused
    refused = fails("train_snn_policy.py", "--demos", demos, "--out", tmp_path / "policies",
                    cwd=tmp_path)
    assert "snn_policy.pt exists" in refused and "--overwrite" in refused
    assert all(p.read_bytes() == content for p, content in saved.items())
    refused = fails("train_snn_policy.py", "--demos", tmp_path / "typo.npz", "--out",
                    tmp_path / "other", cwd=tmp_path)
    assert "typo.npz: no such file" in refused and not (tmp_path / "other").exists()
    refused = fails("evaluate_policy.py", "--policy", tmp_path / "missing.pt", cwd=tmp_path)
    assert "no policy file" in refused and "env record" not in refused


def fails(script: str, *args: str | Path, cwd: Path) -> str:
    """Run ``examples/<script>``, which must refuse at once (argparse's status 2); its stderr."""
    result = subprocess.run([sys.executable, str(EXAMPLES / script), *map(str, args)],
                            cwd=cwd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, f"{script} did not refuse:\n{result.stderr[-3000:]}"
    return result.stderr


@pytest.mark.parametrize("script, args", [("synthetic.py", ["--quick"]),
                                          ("recurrent_snn.py", ["--quick"]),
                                          ("fly_env.py", [])])
def test_the_other_examples_run_and_draw_their_figures(tmp_path, script, args):
    run(script, *args, "--out", tmp_path / "out", cwd=tmp_path)
    assert any(path.suffix == ".png" for path in (tmp_path / "out").iterdir())
