"""The RL Baselines3 Zoo recipe, end to end with the real Zoo (the zoo and video extras, which
the test command installs): train, enjoy, record a video."""

import subprocess
import sys
from pathlib import Path

import pytest
from stable_baselines3 import PPO

from snn_policy import SNNPolicy
from snnpc.zoo import main

ROOT = Path(__file__).resolve().parents[2]
HYPERPARAMS = ROOT / "examples" / "zoo" / "ppo.yml"
ENV = ["--algo", "ppo", "--env", "QuadrotorObstacle-v0", "--seed", "0"]


def zoo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.slow
def test_the_zoo_trains_plays_and_records_an_snn_policy(tmp_path):
    logs = tmp_path / "logs"
    # The recipe's file, made small: one env, one PPO update of 256 steps.
    trained = zoo("rl_zoo3.train", *ENV, "--gym-packages", "quadrotor_gym",
                  "-conf", str(HYPERPARAMS), "-f", str(logs), "-n", "256", "--eval-freq", "-1",
                  "-params", "n_envs:1", "n_steps:256", "batch_size:64", cwd=tmp_path)
    assert trained.returncode == 0, trained.stderr[-2000:]
    model_path = logs / "ppo" / "QuadrotorObstacle-v0_1" / "QuadrotorObstacle-v0.zip"
    model = PPO.load(model_path, device="cpu")
    assert type(model.policy) is SNNPolicy
    assert model.policy.snn.stochastic_sizes == (2, 0)  # the file's policy_kwargs
    assert model.num_timesteps == 256

    played = zoo("rl_zoo3.enjoy", *ENV, "--gym-packages", "quadrotor_gym", "-f", str(logs),
                 "-n", "40", "--no-render", cwd=tmp_path)
    assert played.returncode == 0, played.stderr[-2000:]

    # record_video has no --gym-packages: without snnpc.zoo the env is unknown to it.
    videos = tmp_path / "videos"
    bare = zoo("rl_zoo3.record_video", *ENV, "-f", str(logs), "-n", "10", "-o", str(videos),
               cwd=tmp_path)
    assert bare.returncode != 0 and "QuadrotorObstacle-v0" in bare.stderr
    recorded = zoo("snnpc.zoo", "record_video", *ENV, "-f", str(logs), "-n", "10",
                   "-o", str(videos), cwd=tmp_path)
    assert recorded.returncode == 0, recorded.stderr[-2000:]
    movies = list(videos.glob("*.mp4"))
    assert len(movies) == 1 and movies[0].stat().st_size > 1000


def test_an_unknown_zoo_script_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exited:
        main(["fly"])
    assert exited.value.code == 2
    assert "usage: python -m snnpc.zoo" in capsys.readouterr().err


def test_the_zoos_default_log_folder_is_ignored_by_git():
    # rl_zoo3.train writes to ./logs unless told otherwise; a user's clone should not see it.
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    result = subprocess.run(["git", "check-ignore", "-q", "logs/ppo/QuadrotorObstacle-v0_1"],
                            cwd=ROOT, capture_output=True)
    assert result.returncode == 0, "logs/ is not in .gitignore"


def test_the_zoo_extra_declares_what_enjoy_imports():
    # rl_zoo3's enjoy script imports requests without declaring it: the extra does.
    from importlib.metadata import requires

    zoo_requirements = [r for r in requires("snnpc") or [] if 'extra == "zoo"' in r]
    assert any(r.startswith("requests") for r in zoo_requirements), zoo_requirements
    subprocess.run([sys.executable, "-c", "import rl_zoo3.enjoy"], check=True, timeout=300)
