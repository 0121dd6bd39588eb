"""The multi-modal peers' rows of Table 1 (``snnpc reproduce --methods``): MDN-tuned, Diffusion,
Flow beside today's rows, resumable, independent of the worker count; the default rows unchanged.
"""

import json
import re

import numpy as np
import pytest
import torch
from gymnasium import spaces

from snn_policy import MDN, GenerativePolicy
from snnpc import pipeline
from snnpc.actors import SampleActor
from snnpc.cli import main
from snnpc.report import plot_training_curves
from snnpc.stages import evaluation, training

DEFAULT_ROWS = ["MLP", "SNN(1)", "SNN(3)", "MDN", "RSNN"]  # today's rows of a quick run
PEERS = ["MDN-tuned", "Diffusion", "Flow"]
ALL_KINDS = ["MLP", "SNN", "MDN", "RSNN", *PEERS]


def reproduce(out, *options):
    """``snnpc reproduce --quick`` into ``out``; asserts it succeeds."""
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress", *options]) == 0
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def peers_run(tmp_path_factory):
    """One quick run with every method, the peers included (several seconds)."""
    out = tmp_path_factory.mktemp("runs") / "peers"
    reproduce(out, "--methods", *ALL_KINDS)
    return out


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """One quick run with the default methods (no --methods)."""
    out = tmp_path_factory.mktemp("runs") / "default"
    reproduce(out)
    return out


@pytest.mark.slow
def test_a_quick_run_with_all_peers_writes_their_rows(peers_run):
    results = json.loads((peers_run / "results.json").read_text())
    assert set(results["methods"]) == {*DEFAULT_ROWS, *PEERS}  # results.json sorts its keys
    assert results["settings"]["methods"] == ALL_KINDS
    table = (peers_run / "table1.md").read_text()
    lines = table.splitlines()
    body = lines[lines.index(next(line for line in lines if line.startswith("|---"))) + 1:]
    rows = [line.split(" | ")[0].removeprefix("| ") for line in body]
    assert rows == [*DEFAULT_ROWS, *PEERS]  # in the order of --methods
    for name in [*DEFAULT_ROWS, *PEERS]:
        assert f"| {name} |" in table
        assert results["methods"][name]["n_rollouts"] == results["settings"]["test_rollouts"]
        assert (peers_run / "models" / "seed0" / f"{name}.pt").exists()
        assert (peers_run / "evaluation" / "seed0" / f"{name}.json").exists()
    assert (peers_run / "training_curves.png").stat().st_size > 0
    histories = results["training"][0]
    for kind in ("Diffusion", "Flow"):
        assert "train_log_likelihood" not in histories[kind]
        assert len(histories[kind]["loss"]) == results["settings"]["peer_epochs"]
    selection = histories["MDN-tuned"]["selection"]
    grid = [(k, lr) for k in results["settings"]["mdn_components_grid"]
            for lr in results["settings"]["mdn_lr_grid"]]
    assert [(s["n_components"], s["lr"]) for s in selection["scores"]] == grid
    assert (selection["n_components"], selection["lr"]) in grid
    best = max(s["validation_log_likelihood"] for s in selection["scores"])
    assert any(s["validation_log_likelihood"] == best
               and (s["n_components"], s["lr"]) == (selection["n_components"], selection["lr"])
               for s in selection["scores"])
    # Whole training conditions held out: some, not all, of the demonstrations' conditions.
    n_conditions = results["settings"]["n_conditions"]
    assert 0 < len(selection["validation_conditions"]) < n_conditions
    assert set(selection["validation_conditions"]) <= set(range(n_conditions))
    assert len(histories["MDN-tuned"]["train_log_likelihood"]) == results["settings"]["epochs"]


@pytest.mark.slow
def test_the_saved_peers_load_as_their_classes(peers_run):
    folder = peers_run / "models" / "seed0"
    diffusion = training.load_model("Diffusion", folder / "Diffusion.pt")
    flow = training.load_model("Flow", folder / "Flow.pt")
    tuned = training.load_model("MDN-tuned", folder / "MDN-tuned.pt")
    assert isinstance(diffusion, GenerativePolicy) and diffusion.kind == "diffusion"
    assert isinstance(flow, GenerativePolicy) and flow.kind == "flow"
    assert isinstance(tuned, MDN)
    results = json.loads((peers_run / "results.json").read_text())
    assert tuned.n_components == results["training"][0]["MDN-tuned"]["selection"]["n_components"]
    settings = results["settings"]
    for policy, steps in ((diffusion, settings["diffusion_steps"]),
                          (flow, settings["flow_steps"])):
        assert policy.model.hidden_sizes == tuple(settings["peer_hidden_sizes"])
        assert policy.model.n_steps == steps


@pytest.mark.slow
def test_a_rerun_resumes_without_retraining(peers_run, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("retrained on a resumed run")

    monkeypatch.setattr(training, "GenerativeTrainer", refuse)
    monkeypatch.setattr(training, "tune_mdn", refuse)
    monkeypatch.setattr(training.EMTrainer, "fit", refuse)
    stamps = {p: p.stat().st_mtime_ns for p in peers_run.rglob("*")
              if p.suffix in {".pt", ".npz"} or p.parent.name == "seed0"}
    before = json.loads((peers_run / "results.json").read_text())
    after = reproduce(peers_run, "--methods", *ALL_KINDS)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert after["methods"] == before["methods"]


@pytest.mark.slow
def test_the_peers_rollouts_do_not_depend_on_the_worker_count(peers_run):
    settings = pipeline.Settings.quick(test_rollouts=evaluation.EVALUATION_BATCH + 3)
    seeds = pipeline.Seeds.from_settings(settings)
    states = evaluation.test_conditions(settings, seeds)
    for name in PEERS:
        model = training.load_model(name, peers_run / "models" / "seed0" / f"{name}.pt")
        results = [
            [r.to_dict() for r in evaluation.evaluate(
                settings, evaluation.make_actor(model, seed=7), states, workers=w)]
            for w in (1, 2)
        ]
        assert results[0] == results[1], name
        assert [r["condition"] for r in results[0]] == list(range(settings.test_rollouts))


@pytest.mark.slow
def test_the_default_rows_are_unchanged_by_the_peers(peers_run, default_run):
    default = json.loads((default_run / "results.json").read_text())
    peers = json.loads((peers_run / "results.json").read_text())
    assert set(default["methods"]) == set(DEFAULT_ROWS)
    assert default["settings"]["methods"] == ["MLP", "SNN", "MDN", "RSNN"]
    for name in DEFAULT_ROWS:
        assert peers["methods"][name] == default["methods"][name], name
        path = f"evaluation/seed0/{name}.json"
        assert (peers_run / path).read_bytes() == (default_run / path).read_bytes(), name
    assert not (default_run / "models" / "seed0" / "Diffusion.pt").exists()


@pytest.mark.slow
def test_the_default_methods_passed_explicitly_are_the_same_run(default_run):
    stamps = {p: p.stat().st_mtime_ns for p in default_run.rglob("*") if p.suffix == ".pt"}
    before = json.loads((default_run / "results.json").read_text())
    after = reproduce(default_run, "--methods", "MLP", "SNN", "MDN", "RSNN")
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # same settings: resumed
    assert after["methods"] == before["methods"]


def test_the_default_methods_are_todays_rows():
    assert pipeline.Settings().methods == ("MLP", "SNN", "MDN", "RSNN")
    assert pipeline.Settings().method_names == ["MLP", "SNN(5)", "SNN(10)", "SNN(15)", "MDN",
                                                "RSNN"]
    assert pipeline.Settings(rsnn=False).method_names[-1] == "MDN"
    assert pipeline.Settings.quick(methods=["Flow", "MLP"]).method_names == ["Flow", "MLP"]


@pytest.mark.parametrize(("methods", "message"), [
    (["Transformer"], "unknown method 'Transformer': expected some of MLP SNN MDN RSNN"),
    (["SNN(5)"], "unknown method 'SNN(5)'"),
    (["MLP", "Flow", "MLP"], "methods names MLP more than once"),
    (["RSNN", "Flow"], "the RSNN's warm start (rsnn_warm_start) needs the SNN"),
])
def test_bad_methods_are_a_one_line_cli_error(tmp_path, capsys, methods, message):
    out = tmp_path / "x"
    assert main(["reproduce", "--quick", "--methods", *methods, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.startswith("snnpc reproduce: ") and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize(("overrides", "message"), [
    ({"methods": "MLP"}, "methods must be a sequence of method kinds"),
    ({"methods": ()}, "methods must name at least one of"),
    ({"methods": ("MDN-tuned",), "n_conditions": 1}, "it needs n_conditions >= 2"),
    ({"diffusion_steps": 3}, "diffusion_steps must divide the diffusion model's 16"),
    ({"flow_steps": 0}, "flow_steps must be >= 1"),
    ({"peer_epochs": 0}, "peer_epochs must be >= 1"),
    ({"peer_batch_size": 0}, "peer_batch_size must be >= 1"),
    ({"peer_lr": 0.0}, "peer_lr must be finite and > 0"),
    ({"peer_lr": float("nan")}, "peer_lr must be finite and > 0"),
    ({"peer_hidden_sizes": ()}, "peer_hidden_sizes must not be empty"),
    ({"peer_hidden_sizes": (32, 0)}, "peer_hidden_sizes must hold integers >= 1"),
    ({"mdn_components_grid": (2, 1.5)}, "mdn_components_grid must hold integers >= 1"),
    ({"mdn_lr_grid": ()}, "mdn_lr_grid must not be empty"),
    ({"mdn_lr_grid": (1e-3, -1.0)}, "mdn_lr_grid must be finite and > 0"),
])
def test_bad_peer_settings_are_named(overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        pipeline.Settings(**overrides)


def test_the_peer_settings_divide_the_diffusion_timesteps():
    assert pipeline.Settings(diffusion_steps=4, methods=("Diffusion",)).diffusion_steps == 4
    peers = training.build_models(pipeline.Settings.quick(methods=("Diffusion", "Flow"),
                                                          diffusion_steps=8, flow_steps=3), 0)
    assert list(peers) == ["Diffusion", "Flow"]
    assert (peers["Diffusion"].model.n_steps, peers["Flow"].model.n_steps) == (8, 3)


def test_building_peers_leaves_the_other_models_and_the_global_generator_alone():
    base = pipeline.Settings.quick()
    with_peers = pipeline.Settings.quick(methods=ALL_KINDS)
    first = training.build_models(base, seed=3)
    after_base = torch.get_rng_state()
    second = training.build_models(with_peers, seed=3)
    assert torch.equal(torch.get_rng_state(), after_base)
    assert "MDN-tuned" not in second  # tune_mdn builds it
    for kind, model in first.items():
        for a, b in zip(model.state_dict().values(), second[kind].state_dict().values(),
                        strict=True):
            assert torch.equal(a, b), kind


def small_policy(kind="flow"):
    box = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
    torch.manual_seed(0)
    return GenerativePolicy(box, spaces.Box(-1.0, 1.0, (2,), dtype=np.float32), kind=kind,
                            network_kwargs=dict(hidden_sizes=(8,), n_steps=2))


@pytest.mark.parametrize("kind", ["flow", "diffusion"])
def test_the_sample_actor_draws_per_episode(kind):
    policy = small_policy(kind)
    actor = evaluation.make_actor(policy, seed=5)
    assert isinstance(actor, SampleActor)
    obs = np.random.default_rng(0).uniform(-1, 1, (3, 3)).astype(np.float32)
    actor.reset([4, 9, 2])
    together = [actor.act(obs, np.ones(3, dtype=bool)) for _ in range(3)]
    actor.reset([9])
    alone = [actor.act(obs[1:2], np.ones(1, dtype=bool)) for _ in range(3)]
    for step in range(3):  # episode 9's draws do not depend on its neighbours
        np.testing.assert_allclose(together[step][1], alone[step][0], rtol=1e-5, atol=1e-6)
    assert not np.allclose(together[0][0], together[0][1])  # episodes draw apart
    assert not np.allclose(together[0], together[1])  # a fresh sample at every step
    other = SampleActor(policy, seed=6)
    other.reset([4, 9, 2])
    assert not np.allclose(other.act(obs, np.ones(3, dtype=bool)), together[0])


def test_training_curves_without_a_likelihood(tmp_path):
    histories = [{"SNN": {"train_log_likelihood": [1.0, 2.0]},
                  "Flow": {"loss": [1.2, 0.9, 0.8]}, "Odd": {"seconds": 1.0}}]
    plot_training_curves(tmp_path / "curves.png", histories)
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_the_end_of_the_annealing_is_marked_where_the_curves_jump():
    from snnpc.report import training_curves_figure

    histories = [{"SNN": {"train_log_likelihood": [-9.0] * 8 + [2.0] * 7, "annealed_epochs": 8},
                  "MLP": {"train_log_likelihood": [1.0] * 15, "annealed_epochs": 0}}]
    ax = training_curves_figure(histories).axes[0]
    marks = [line for line in ax.get_lines() if line.get_linestyle() == ":"]
    assert len(marks) == 1 and marks[0].get_xdata()[0] == 8.5  # between epochs 8 and 9
    assert "annealing ends (SNN)" in marks[0].get_label()
