"""`snnpc benchmark --quick`: a task x method x seed grid, checked against its per-seed runs.

One quick grid (both tasks, base seeds 0 and 1, MLP SNN Flow; 12-17 s on 2 shared cores) is
run once for the module; its aggregates are recomputed here from the per-seed runs' own
``results.json`` files (not through `snnpc.benchmark`), with scipy's t and Wilson intervals.
"""

import json
import math
import shutil

import numpy as np
import pytest
from scipy import stats

from snnpc.cli import main

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TASKS = ["quadrotor", "avoiding"]
METHODS = ["MLP", "SNN", "Flow"]
SEEDS = [0, 1]
GRID = ["benchmark", "--quick", "--tasks", *TASKS, "--methods", *METHODS, "--seeds",
        *map(str, SEEDS), "--no-progress"]


def run_cli(out, *extra):
    return main([*GRID, "--out", str(out), *extra])


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("benchmark") / "grid"
    assert run_cli(out) == 0
    return out, json.loads((out / "results.json").read_text())


def own_results(out, task, seed):
    """Per method, the per-seed run's own metrics, read from its own results.json."""
    folder = out / task / f"seed{seed}"
    results = json.loads((folder / "results.json").read_text())
    if task == "quadrotor":
        epochs = results["settings"]["epochs"]
        rows = {m: f"SNN({epochs})" if m == "SNN" else m for m in METHODS}
        summaries = {m: results["methods"][rows[m]]["per_seed"][0] for m in METHODS}
        return {m: {"n": s["n_rollouts"], "success": s["success_rate"],
                    "entropy": s["side_entropy"], "crash": s["crash_rate"]}
                for m, s in summaries.items()}
    by_method = {r["method"]: r for r in results["results"]}
    return {m: {"n": by_method[m]["summary"]["n_rollouts"],
                "success": by_method[m]["summary"]["success_rate"],
                "entropy": by_method[m]["summary"]["entropy"],
                "inference": by_method[m]["timings"]["inference_seconds"]} for m in METHODS}


def t_interval(values):
    """scipy's 95% Student-t interval of the mean (degenerate when every value is the same)."""
    values = np.asarray(values, dtype=float)
    if np.std(values) == 0:
        return [values[0], values[0]]
    return list(stats.t.interval(0.95, len(values) - 1, loc=values.mean(),
                                 scale=stats.sem(values)))


def wilson(events, total):
    ci = stats.binomtest(events, total).proportion_ci(0.95, method="wilson")
    return [ci.low, ci.high]


# Aggregates are means and intervals of a few floats computed in another order and by other
# code (scipy): they agree to float rounding, far inside 1e-9.
CLOSE = dict(rel=1e-9, abs=1e-12)
# snnpc's Wilson interval takes z = 1.96, scipy the exact 1.959964: with tens of rollouts the
# bounds move by about 1e-5.
WILSON = dict(abs=1e-4)


def test_the_grid_writes_its_files_and_one_run_per_task_and_seed(grid):
    out, results = grid
    for name in ("settings.json", "results.json", "benchmark.md"):
        assert (out / name).stat().st_size > 0
    assert (out / "benchmark.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # results.json's keys are sorted; the grid's order is in its settings
    assert results["settings"]["tasks"] == TASKS and results["settings"]["methods"] == METHODS
    assert set(results["tasks"]) == set(TASKS)
    table = (out / "benchmark.md").read_text()
    for task in TASKS:
        assert f"## {task} (" in table
        assert set(results["tasks"][task]["methods"]) == set(METHODS)
        for seed in SEEDS:
            assert (out / task / f"seed{seed}" / "settings.json").exists()
    for method in METHODS:
        assert table.count(f"| {method} |") == len(TASKS)


def test_results_equal_the_per_seed_runs_reaggregated(grid):
    out, results = grid
    for task in TASKS:
        per_seed = [own_results(out, task, seed) for seed in SEEDS]
        for method in METHODS:
            entry = results["tasks"][task]["methods"][method]
            assert entry["seeds"] == SEEDS
            own = [seed[method] for seed in per_seed]
            success = [o["success"] for o in own]
            assert entry["success_rate"]["per_seed"] == success
            assert entry["success_rate"]["mean"] == pytest.approx(np.mean(success), **CLOSE)
            assert entry["success_rate"]["interval_across_seeds"] == pytest.approx(
                t_interval(success), **CLOSE)
            events = sum(round(o["success"] * o["n"]) for o in own)
            total = sum(o["n"] for o in own)
            pooled = entry["success_rate"]["pooled"]
            assert (pooled["events"], pooled["rollouts"]) == (events, total)
            assert pooled["interval"] == pytest.approx(wilson(events, total), **WILSON)

            entropy = [o["entropy"] for o in own]
            got = entry["entropy"]["per_seed"]
            assert [None if e is None or math.isnan(e) else e for e in got] == [
                None if e is None or math.isnan(e) else e for e in entropy]
            defined = [e for e in entropy if e is not None and not math.isnan(e)]
            assert entry["entropy"]["seeds_defined"] == len(defined)
            if defined:
                assert entry["entropy"]["mean"] == pytest.approx(np.mean(defined), **CLOSE)
            low, high = entry["entropy"]["interval_pooled_rollouts"]
            if low is not None:
                assert 0 <= low <= high <= 1

            if task == "quadrotor":
                crash = [o["crash"] for o in own]
                assert entry["crash_rate"]["mean"] == pytest.approx(np.mean(crash), **CLOSE)
                crashes = sum(round(c * o["n"]) for c, o in zip(crash, own, strict=True))
                assert entry["crash_rate"]["pooled"]["interval"] == pytest.approx(
                    wilson(crashes, total), **WILSON)
                assert entry["inference_seconds"] is None
            else:
                assert entry["crash_rate"] is None
                inference = [o["inference"] for o in own]
                assert entry["inference_seconds"]["per_seed"] == inference
                assert entry["inference_seconds"]["mean"] == pytest.approx(np.mean(inference),
                                                                           **CLOSE)


def artifact_stamps(out):
    """mtime of every checksummed artifact of every per-seed run folder of ``out``."""
    stamps = {}
    for manifest in out.glob("*/seed*/checksums.json"):
        for key in json.loads(manifest.read_text())["sha256"]:
            path = manifest.parent / key
            stamps[path] = path.stat().st_mtime_ns
    return stamps


def test_a_second_run_resumes_without_recomputing(grid):
    out, results = grid
    stamps = artifact_stamps(out)
    # demonstrations, models and rollouts of 2 tasks x 2 seeds x 3 methods
    assert len(stamps) >= len(TASKS) * len(SEEDS) * len(METHODS)
    assert run_cli(out) == 0
    assert artifact_stamps(out) == stamps
    again = json.loads((out / "results.json").read_text())
    assert {k: v for k, v in again.items() if k != "wall_seconds"} == {
        k: v for k, v in results.items() if k != "wall_seconds"}


def test_changed_settings_are_refused_without_force(grid, tmp_path, capsys):
    out, _ = grid
    copy = shutil.copytree(out, tmp_path / "copy")
    before = (copy / "results.json").read_text()
    capsys.readouterr()
    assert run_cli(copy, "--test-rollouts", "8") == 2
    error = capsys.readouterr().err.strip()
    assert "\n" not in error and "other settings" in error and "test_rollouts" in error
    assert (copy / "results.json").read_text() == before
    # --force starts afresh: the old per-seed runs are gone.
    assert main(["benchmark", "--quick", "--tasks", "avoiding", "--methods", "MLP", "--seeds",
                 "0", "--out", str(copy), "--no-progress", "--force"]) == 0
    assert not (copy / "quadrotor").exists()
    assert set(json.loads((copy / "results.json").read_text())["tasks"]) == {"avoiding"}


@pytest.mark.parametrize("args, named", [
    (["--tasks", "cartpole"], "unknown task 'cartpole'"),
    (["--methods", "PPO"], "unknown method 'PPO'"),
    (["--tasks", "avoiding", "--obs-mode", "laser"], "--tasks leaves the quadrotor out"),
    (["--seeds", "-1"], "seeds must be integers >= 0"),
    (["--methods", "RSNN"], "quadrotor: the RSNN's warm start"),
])
def test_an_invalid_grid_is_one_line_and_exit_2(tmp_path, capsys, args, named):
    out = tmp_path / "never"
    assert main(["benchmark", "--quick", "--out", str(out), *args]) == 2
    error = capsys.readouterr().err.strip()
    assert "\n" not in error and error.startswith("snnpc benchmark: ") and named in error
    assert not out.exists()


def records_without_timings(results, seed):
    index = results["settings"]["seeds"].index(seed)
    return {task: {method: {k: v for k, v in entry["per_seed"][index].items()
                            if k != "inference_seconds"}
                   for method, entry in table["methods"].items()}
            for task, table in results["tasks"].items()}


@pytest.mark.slow  # a second grid (6 s); the rest of the module takes about 20 s
def test_the_same_seed_gives_the_same_results(grid, tmp_path):
    """Seed 1 alone, in a grid of its own, gives the per-rollout outcomes of seed 1 above.

    Every draw of a per-seed run follows from its base seed alone; its runs are the same code
    on the same batch shapes, so the outcomes and metrics are compared exactly.
    """
    _, results = grid
    out = tmp_path / "seed1"
    assert main(["benchmark", "--quick", "--tasks", *TASKS, "--methods", *METHODS, "--seeds",
                 "1", "--no-progress", "--out", str(out)]) == 0
    alone = json.loads((out / "results.json").read_text())
    assert alone["settings"]["seeds"] == [1]
    assert records_without_timings(alone, 1) == records_without_timings(results, 1)


def test_the_pooled_entropy_interval_matches_the_delta_method():
    """Two seeds of 2000 successful rollouts, 30% in one mode, 70% in another.

    The entropy (normalized by log 24) of a binary split p over n rollouts has the delta-method
    standard error |log((1 - p) / p)| sqrt(p (1 - p) / n) / log 24; the mean of two seeds has
    that over sqrt(2). The bootstrap's 95% interval spans about 2 x 1.96 of it.
    """
    from snnpc.evaluation import entropy_bootstrap_interval
    from snnpc.tasks.avoiding.task import AVOIDING

    avoiding_entropy = AVOIDING.entropy

    n, p = 2000, 0.3
    labels = np.array([0] * int(p * n) + [5] * (n - int(p * n)))
    outcomes = [(np.ones(n, bool), labels)] * 2
    low, high = entropy_bootstrap_interval(outcomes, avoiding_entropy, bootstrap=1000, seed=0)
    se = abs(math.log((1 - p) / p)) * math.sqrt(p * (1 - p) / n) / math.log(24) / math.sqrt(2)
    # 1000 resamples place the 2.5th and 97.5th percentiles within a few % of their limits
    assert high - low == pytest.approx(2 * 1.96 * se, rel=0.15)
    estimate = avoiding_entropy(labels)
    assert low < estimate < high
    # every seed's successes in one mode: every resample has entropy 0
    one_mode = [(np.ones(50, bool), np.full(50, 3))] * 2
    assert entropy_bootstrap_interval(one_mode, avoiding_entropy, bootstrap=50) == (0.0, 0.0)


def test_the_snn_draws_reach_every_tasks_settings():
    from snnpc.benchmark import TASKS, GridSettings

    grid = GridSettings(methods=("MLP", "SNN"), seeds=(0,), quick=True, snn_draws="episode")
    plain = GridSettings(methods=("MLP", "SNN"), seeds=(0,), quick=True)
    for task in TASKS:
        assert grid.task_settings(task, 0).snn_draws == "episode"
        assert plain.task_settings(task, 0).snn_draws == "step"


def test_a_method_a_task_lacks_is_refused(monkeypatch):
    """No task lacks a method today; a task of fewer methods makes the grid refuse the rest."""
    import dataclasses

    import snnpc.benchmark as grid_module
    from snnpc.tasks.avoiding.task import AVOIDING

    fewer = dataclasses.replace(AVOIDING, methods=("MLP", "SNN"))
    monkeypatch.setattr(grid_module, "TASKS", {**grid_module.TASKS, "avoiding": fewer})
    with pytest.raises(grid_module.GridError, match=r"the avoiding task has no method MDN "
                                                    r"\(its methods: MLP SNN\)"):
        grid_module.GridSettings(tasks=("avoiding",), methods=("MLP", "MDN"), seeds=(0,))


def test_a_tasks_own_options_reach_it_alone():
    from snnpc.benchmark import GridError, GridSettings

    grid = GridSettings(tasks=("quadrotor", "avoiding"), methods=("MLP",), seeds=(0,),
                        quick=True, options={"quadrotor": {"obs_mode": "laser"}})
    assert grid.task_settings("quadrotor", 0).obs_mode == "laser"
    assert "obs_mode" not in grid.task_settings("avoiding", 0).to_dict()
    assert grid.to_dict()["options"] == {"quadrotor": {"obs_mode": "laser"}}
    with pytest.raises(GridError, match="options for the quadrotor task, which the grid does "
                                        "not run"):
        GridSettings(tasks=("avoiding",), methods=("MLP",), seeds=(0,),
                     options={"quadrotor": {"obs_mode": "laser"}})
    with pytest.raises(GridError, match=r"avoiding: .*hidden"):
        GridSettings(tasks=("avoiding",), methods=("MLP",), seeds=(0,),
                     options={"avoiding": {"hidden_size": (8,)}})
