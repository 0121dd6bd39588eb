"""The imitation benchmark on D3IL's Avoiding: a quick run of every method, its files, resuming.

The benchmark's code knows no task; Avoiding (`snnpc.tasks.avoiding.task.AVOIDING`) is the task
these tests run it on (PointMaze's own run is in tests/snnpc/tasks/pointmaze).
"""

import importlib.util
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from snnpc.imitation import METHODS, BenchmarkSettings, SeedValues
from snnpc.imitation import run_benchmark as run_task
from snnpc.imitation.files import model_path, result_path
from snnpc.imitation.methods import ActorPredictor
from snnpc.runfolder import ArtifactError, RunFolderError, RunFolderLockedError
from snnpc.tasks.avoiding.task import AVOIDING

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[3]


def run_benchmark(settings, seeds, out, **kwargs):
    """`snnpc.imitation.run_benchmark` on the Avoiding task."""
    return run_task(AVOIDING, settings, seeds, out, **kwargs)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("avoiding")
    start = time.perf_counter()
    report = run_benchmark(BenchmarkSettings.quick(), [0], out, progress=False)
    return out, report, time.perf_counter() - start


def in_unit_interval(value):
    return 0.0 <= value <= 1.0


def test_a_quick_run_of_every_method_writes_the_report(quick_run):
    out, report, seconds = quick_run
    assert seconds < 30
    for name in ("results.json", "results.md", "paths.png", "settings.json"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "results.json").read_text())["methods"].keys() == set(METHODS)
    assert list(report["methods"]) == list(METHODS)
    assert report["seeds"] == [0] and report["settings"]["test_rollouts"] == 48
    table = (out / "results.md").read_text()
    for method in METHODS:
        assert f"| {method} |" in table
        entry = report["methods"][method]
        for key in ("success_rate", "entropy", "score"):
            assert in_unit_interval(entry[key]["mean"]), (method, key)
        low, high = entry["pooled"]["success_interval"]
        assert 0 <= low <= entry["success_rate"]["mean"] + 1e-9 and low <= high <= 1
        assert all(in_unit_interval(v) for v in entry["pooled"]["entropy_interval"])
        assert entry["training_seconds"]["mean"] > 0
        assert 0 < entry["inference_seconds"]["mean"] < 1
        assert 0 <= min(entry["modes_reached"]) and max(entry["modes_reached"]) <= 24
        assert result_path(out, method, 0).exists()
        with np.load(result_path(out, method, 0).with_suffix(".npz")) as data:
            assert len(data["successes"]) == len(data["lengths"]) == 48
        # The saved model loads with its env, and flies Avoiding-v0's spaces.
        import gymnasium as gym

        from snnpc.policy_files import load_policy

        env = gym.make("Avoiding-v0")
        _, env_id, _ = load_policy(model_path(out, method, 0), env=env)
        assert env_id == "Avoiding-v0"
        env.close()
    results = {r["method"]: r for r in report["results"]}
    for method in METHODS:
        summary = results[method]["summary"]
        assert summary["n_rollouts"] == 48
        assert sum(summary["mode_counts"]) == round(48 * summary["success_rate"])
        assert results[method]["demonstrations"]["trajectories"] == 24
    # The same demonstrations for every method of a seed.
    assert len({json.dumps(r["demonstrations"]) for r in results.values()}) == 1
    # MDN-tuned records its grid; the RSNN started from the seed's saved SNN.
    assert len(results["MDN-tuned"]["training"]["selection"]["scores"]) == 2
    assert results["RSNN"]["training"]["snn_seconds"] == pytest.approx(
        results["SNN"]["training"]["seconds"])


def paths_of(out, method):
    with np.load(result_path(out, method, 0).with_suffix(".npz")) as data:
        return np.split(data["points"], np.cumsum(data["lengths"])[:-1])


def test_the_stochastic_policies_spread_their_rollouts_and_the_mlp_does_not(quick_run):
    """The real check that holds at quick sizes: every multi-modal method's draws reach the env.

    The stronger check (the SNN and a peer succeed with more behaviour entropy than the MLP)
    does not hold reliably here, nor at full size on every seed (docs/history/results-log.md,
    "D3IL's Avoiding task": the MLP succeeds on 0 or all of its rollouts depending on the seed, the
    feed-forward SNN's entropy is 0.00 on one of five seeds).
    """
    out, _, _ = quick_run
    mlp = paths_of(out, "MLP")
    assert all(np.array_equal(p, mlp[0]) for p in mlp)
    for method in ("SNN", "MDN-tuned", "RSNN", "Diffusion", "Flow"):
        paths = paths_of(out, method)
        spread = max(np.abs(p[:n] - paths[0][:n]).max()
                     for p in paths for n in [min(len(p), len(paths[0]))])
        assert spread > 1e-4, method


def test_a_second_run_resumes_without_training(quick_run):
    out, report, _ = quick_run
    stamps = {m: result_path(out, m, 0).stat().st_mtime_ns for m in METHODS}
    start = time.perf_counter()
    again = run_benchmark(BenchmarkSettings.quick(), [0], out, progress=False)
    assert time.perf_counter() - start < 10
    assert {m: result_path(out, m, 0).stat().st_mtime_ns for m in METHODS} == stamps
    assert again["methods"] == report["methods"]
    with pytest.raises(RunFolderError, match="epochs"):
        run_benchmark(BenchmarkSettings.quick(epochs=5), [0], out, progress=False)


def test_the_cli_reports_from_a_finished_folder(quick_run, capsys, tmp_path):
    out, report, _ = quick_run
    out = Path(shutil.copytree(out, tmp_path / "copy"))
    spec = importlib.util.spec_from_file_location("imitation_cli", ROOT / "benchmarks" /
                                                  "imitation.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    loaded = module.main(["--quick", "--seeds", "1", "--methods", "MLP", "SNN", "--out",
                          str(out), "--no-progress"])
    assert list(loaded["methods"]) == ["MLP", "SNN"]
    assert loaded["methods"]["SNN"] == report["methods"]["SNN"]
    assert "| SNN |" in capsys.readouterr().out


def test_seeds_and_settings():
    assert len(set(vars(SeedValues.of(0)).values())) == 3
    assert SeedValues.of(0) != SeedValues.of(1)
    with pytest.raises(ValueError, match="methods"):
        BenchmarkSettings(methods=("MLP", "PPO"))
    with pytest.raises(ValueError, match="epochs"):
        BenchmarkSettings(epochs=0)
    with pytest.raises(ValueError, match=r"snn_draws must be one of \('step', 'episode'\)"):
        BenchmarkSettings(snn_draws="sometimes")


def test_episode_draws_fly_the_same_trained_snn_differently(quick_run, tmp_path):
    out = quick_run[0]
    held = run_benchmark(BenchmarkSettings.quick(methods=("SNN",), snn_draws="episode"), [0],
                         tmp_path / "held", progress=False)
    step_run = json.loads(result_path(out, "SNN", 0).read_text())
    held_run = json.loads(result_path(tmp_path / "held", "SNN", 0).read_text())
    # The same seeds train the same SNN (its training record is equal); only the draws of the
    # evaluation differ, so its rollouts do.
    def untimed(record):
        return {k: v for k, v in record.items() if k not in ("seconds", "epoch_seconds")}

    assert untimed(held_run["training"]) == untimed(step_run["training"])
    step_paths = np.load(out / "runs" / "SNN" / "seed0.npz")["points"]
    held_paths = np.load(tmp_path / "held" / "runs" / "SNN" / "seed0.npz")["points"]
    assert not np.array_equal(step_paths, held_paths)
    assert held["settings"]["snn_draws"] == "episode"


class Recorder:
    def __init__(self):
        self.resets = []

    def reset(self, episode_ids):
        self.resets.append(list(episode_ids))

    def act(self, observations, active):
        return np.full((len(observations), 2), 0.5)


def test_actor_predictor_resets_all_episodes_together_and_clips():
    actor = Recorder()
    predictor = ActorPredictor(actor, np.full(2, -0.02), np.full(2, 0.02))
    actions, state = predictor.predict(np.zeros((3, 4)), episode_start=np.ones(3, bool))
    assert actor.resets == [[0, 1, 2]] and state is None
    np.testing.assert_array_equal(actions, np.full((3, 2), 0.02, np.float32))
    predictor.predict(np.zeros((3, 4)), episode_start=np.zeros(3, bool))
    assert actor.resets == [[0, 1, 2]]
    with pytest.raises(ValueError, match="all True"):
        predictor.predict(np.zeros((3, 4)), episode_start=np.array([True, False, True]))


def test_the_run_folder_checksums_every_pair_and_refuses_a_corrupt_one(quick_run, tmp_path):
    out, _, _ = quick_run
    manifest = json.loads((out / "checksums.json").read_text())["sha256"]
    for method in METHODS:
        for suffix in (".json", ".npz"):
            assert f"runs/{method}/seed0{suffix}" in manifest
        assert f"models/{method}/seed0.zip" in manifest
    copy = Path(shutil.copytree(out, tmp_path / "copy"))
    npz = result_path(copy, "MLP", 0).with_suffix(".npz")
    npz.write_bytes(npz.read_bytes() + b"\0")
    with pytest.raises(ArtifactError, match=r"seed0\.npz is corrupt"):
        run_benchmark(BenchmarkSettings.quick(), [0], copy, progress=False)


def test_a_folder_in_use_is_refused(held_run):
    folder, _ = held_run
    with pytest.raises(RunFolderLockedError, match="in use"):
        run_benchmark(BenchmarkSettings.quick(methods=("MLP",)), [0], folder, progress=False)
    assert sorted(p.name for p in folder.iterdir()) == ["marker.txt", "settings.json",
                                                        "snnpc.lock"]


def test_two_workers_store_what_one_process_computes(quick_run, tmp_path):
    """The workers compute, the run's process writes: the same results and checksummed files.

    Each pair is trained and evaluated on the same batch shapes in either case, from the same
    seeds, so its summary is compared exactly.
    """
    _, report, _ = quick_run
    methods = ("SNN", "RSNN")
    parallel = run_benchmark(BenchmarkSettings.quick(methods=methods), [0], tmp_path / "w2",
                             workers=2, progress=False)
    one = {r["method"]: r["summary"] for r in report["results"]}
    assert {r["method"]: r["summary"] for r in parallel["results"]} == {m: one[m] for m in methods}
    manifest = json.loads((tmp_path / "w2" / "checksums.json").read_text())["sha256"]
    assert len(manifest) == 4 * len(methods)  # model, its env record, rollouts, result


def test_the_peers_train_as_d3il_trains_them_when_asked(tmp_path):
    settings = BenchmarkSettings.quick(methods=("Diffusion", "Flow"), peer_residual=True,
                                       peer_hidden_sizes=(16, 16), peer_ema_decay=0.9,
                                       peer_target_scaling="standard", peer_targets="actions")
    run_benchmark(settings, [0], tmp_path, progress=False)
    from snn_policy import GenerativePolicy
    from snn_policy.generative import ResidualBlock
    from snnpc.tasks.avoiding.demonstrations import collect_demonstrations

    actions = collect_demonstrations(settings.n_per_mode, SeedValues.of(0).demonstrations
                                     ).transitions()["actions"]
    for method in ("Diffusion", "Flow"):
        policy = GenerativePolicy.load(model_path(tmp_path, method, 0))
        assert any(isinstance(m, ResidualBlock) for m in policy.model.net)
        # z-scored by the executed actions, not mapped from the mean actions' range (the
        # trainer's mean is a float32 sum: round-off of 1e-4 relative at most here)
        scale = policy.model.target_normalizer
        np.testing.assert_allclose(scale.mean.numpy(), actions.mean(axis=0), rtol=1e-4, atol=1e-8)
        np.testing.assert_allclose(scale.std.numpy(), actions.std(axis=0), rtol=1e-4)
        history = json.loads(result_path(tmp_path, method, 0).read_text())
        assert len(history["training"]["loss"]) == settings.peer_epochs, list(history)
    assert json.loads((tmp_path / "results.json").read_text())["settings"][
        "peer_ema_decay"] == 0.9


def test_bad_peer_settings_are_refused():
    with pytest.raises(ValueError, match="peer_targets must be one of"):
        BenchmarkSettings(peer_targets="means")
    with pytest.raises(ValueError, match="ema_decay must be a number in"):
        BenchmarkSettings(peer_ema_decay=1.5)
    with pytest.raises(ValueError, match="target_scaling must be one of"):
        BenchmarkSettings(peer_target_scaling="minmax")


def test_a_method_whose_training_diverges_is_reported_not_fatal(tmp_path, monkeypatch):
    from snn_policy import MDN, EMTrainer

    fit = EMTrainer.fit

    def diverging(self, model, *args, **kwargs):
        if isinstance(model, MDN):
            raise FloatingPointError("EM diverged in epoch 3 (a test); the model keeps its "
                                     "weights from before that epoch")
        return fit(self, model, *args, **kwargs)

    monkeypatch.setattr(EMTrainer, "fit", diverging)
    report = run_benchmark(BenchmarkSettings.quick(methods=("MLP", "MDN")), [0], tmp_path,
                           progress=False)
    assert report["methods"]["MDN"]["diverged"] == [
        {"seed": 0, "reason": "EM diverged in epoch 3 (a test); the model keeps its weights "
                              "from before that epoch"}]
    assert report["methods"]["MLP"]["diverged"] == []
    assert "- MDN, seed 0: EM diverged in epoch 3 (a test)" in (tmp_path / "results.md").read_text()
