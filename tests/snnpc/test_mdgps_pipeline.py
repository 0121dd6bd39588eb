"""``snnpc reproduce --quick --gps-iterations 2 --gps-sampling policy`` end to end: the MLP, the
SNN and the MDN each go through on-policy MDGPS (rows ``MLP it2``, ``SNN(3) it2``, ``MDN it2``
next to their first rows), every saved sample belongs to a controller of its own condition and
side, a resume recomputes nothing, and an iteration recomputed from scratch is the same."""

import json
import shutil

import numpy as np
import pytest
import torch

import gps
from snnpc.cli import main
from snnpc.settings import Settings
from snnpc.stages.training import load_model
from snnpc.tasks import quadrotor

KINDS = ("MLP", "SNN", "MDN")
SAMPLES = 5  # gps_samples: per controller, so 2 x 5 policy samples per two-sided condition


def quick(out, *options):
    assert main(["reproduce", "--quick", "--no-progress", "--out", str(out),
                 "--gps-iterations", "2", "--gps-sampling", "policy", *options]) == 0
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The quick run (about 30 s): the tests that use it are slow."""
    out = tmp_path_factory.mktemp("runs") / "on_policy"
    quick(out)
    return out


@pytest.mark.slow
def test_every_kind_gets_its_rows_and_its_own_iteration_folder(run):
    results = json.loads((run / "results.json").read_text())
    rows = ["MLP", "MLP it2", "SNN(1)", "SNN(3)", "SNN(3) it2", "MDN", "MDN it2", "RSNN"]
    assert set(results["methods"]) == set(rows)  # results.json's keys are sorted
    table = (run / "table1.md").read_text().split("## Guided")[0]
    assert [line.split(" | ")[0][2:] for line in table.splitlines()
            if line.startswith("| ") and not line.startswith("| method")] == rows
    saved = json.loads((run / "settings.json").read_text())
    assert saved["gps_sampling"] == "policy" and saved["gps_methods"] == list(KINDS)
    gps_results = results["gps"]
    assert gps_results["sampling"] == "policy" and gps_results["methods"] == list(KINDS)
    assert [(row["policy"], row["iteration"]) for row in gps_results["iterations"]] == [
        ("MLP", 1), ("MLP", 2), ("SNN(3)", 1), ("SNN(3)", 2), ("MDN", 1), ("MDN", 2)]
    for kind in KINDS:
        folder = run / "gps" / "seed0" / "it2" / kind
        for name in ("samples.npz", "controllers.npz", "policy.pt", "history.json",
                     "record.json", "evaluation.json"):
            assert (folder / name).stat().st_size > 0, (kind, name)
        assert results["methods"][f"{'SNN(3)' if kind == 'SNN' else kind} it2"][
            "n_rollouts"] == 4


@pytest.mark.slow
def test_each_policy_sample_goes_to_a_controller_of_its_condition_and_side(run):
    local = quadrotor.LocalControllers.load(run / "demo_controllers.npz")
    assert local.sides == ("left", "right", "left", "right")  # --quick: 2 conditions
    for kind in KINDS:
        folder = run / "gps" / "seed0" / "it2" / kind
        samples = gps.DemoDataset.load(folder / "samples.npz")
        metadata = samples.metadata
        assert metadata["sampling"] == "policy" and metadata["method"] == kind
        controllers = metadata["controllers"]
        np.testing.assert_array_equal(samples.condition_ids, local.condition_ids[controllers])
        assert [local.sides[c] for c in controllers] == metadata["assigned_sides"]
        for condition in (0, 1):  # every sample of a condition, each drawn once
            drawn = sorted([s for s, c in zip(metadata["samples"], samples.condition_ids,
                                              strict=True) if c == condition]
                           + [e["sample"] for e in metadata["unassigned"]
                              if e["condition"] == condition])
            assert drawn == list(range(2 * SAMPLES))
        assert set(samples.lengths) == {local.horizon}
        record = json.loads((folder / "record.json").read_text())
        counts = np.bincount(controllers, minlength=len(local))
        assert record["sample_counts"] == counts.tolist()
        assert record["kept"] == np.flatnonzero(counts == 0).tolist()
        assert all((kl is None) == (count == 0)
                   for kl, count in zip(record["kls"], counts, strict=True))
        assert all(kl <= bound for kl, bound in zip(record["kls"], record["kl_bounds"],
                                                     strict=True) if kl is not None)


@pytest.mark.slow
def test_a_rerun_recomputes_nothing(run):
    cached = {p: p.stat().st_mtime_ns for p in run.rglob("*")
              if p.is_file() and p.name not in ("results.json", "table1.md")
              and p.suffix != ".png"}
    before = json.loads((run / "results.json").read_text())
    after = quick(run)
    assert {p: p.stat().st_mtime_ns for p in cached} == cached  # nothing rewritten
    assert after["methods"] == before["methods"]
    assert after["gps"]["per_seed"] == before["gps"]["per_seed"]


@pytest.mark.slow
def test_an_iteration_recomputed_from_scratch_is_the_same(run, tmp_path):
    folder = run / "gps" / "seed0" / "it2" / "MDN"
    kept = tmp_path / "MDN"
    shutil.copytree(folder, kept)
    shutil.rmtree(folder)
    before = json.loads((run / "results.json").read_text())
    after = quick(run)
    old, new = (gps.DemoDataset.load(f / "samples.npz") for f in (kept, folder))
    for name in ("states", "actions", "observations", "action_means", "action_covariances"):
        for a, b in zip(getattr(old, name), getattr(new, name), strict=True):
            np.testing.assert_array_equal(a, b)
    assert old.metadata == new.metadata
    for name in ("record.json", "evaluation.json"):
        assert (kept / name).read_text() == (folder / name).read_text()
    old_model, new_model = (load_model("MDN", f / "policy.pt") for f in (kept, folder))
    for (name, a), (_, b) in zip(old_model.state_dict().items(),
                                 new_model.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    assert after["methods"] == before["methods"]


def test_bad_gps_sampling_and_methods_are_named():
    for overrides, name in (({"gps_sampling": "both"}, "gps_sampling"),
                            ({"gps_methods": ("RSNN",)}, "gps_methods"),
                            ({"gps_methods": ()}, "gps_methods"),
                            ({"gps_methods": "SNN"}, "gps_methods"),
                            ({"gps_methods": ("SNN", "SNN")}, "gps_methods")):
        with pytest.raises(ValueError, match=name):
            Settings(**overrides)
    with pytest.raises(ValueError, match="gps_iterations > 1 guides the MDN of gps_methods"):
        Settings(gps_iterations=2, methods=("MLP", "SNN"), gps_methods=("MDN",))
    assert Settings(methods=("MDN", "MLP"), gps_methods=("MLP", "MDN")).gps_kinds == (
        "MDN", "MLP")


def test_bad_gps_flags_are_clear_errors_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["reproduce", "--quick", "--gps-methods", "RSNN", "--out", str(out)]) == 2
    assert "gps_methods must name some of MLP SNN MDN" in capsys.readouterr().err
    assert not out.exists()
