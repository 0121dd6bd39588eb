"""The pipeline's cached models and rollouts: reused when intact, an error naming them when not.

The models are untrained (built and saved in a second), which is all the cache needs.
"""

import re

import pytest
import torch

from snnpc import pipeline
from snnpc.runfolder import ArtifactError, write_json_artifact
from snnpc.stages import evaluation, training

SETTINGS = pipeline.Settings.quick()
SEEDS = pipeline.Seeds.from_settings(SETTINGS)


@pytest.fixture
def cached_models(tmp_path):
    """A run folder whose seed 0 has every model and the histories cached: ``(run, models)``."""
    built = training.build_models(SETTINGS, seed=3)
    models = {name: built[training.method_kind(name)] for name in SETTINGS.method_names}
    folder = tmp_path / "models" / "seed0"
    for name, model in models.items():
        training.save_model(model, tmp_path, folder / f"{name}.pt")
    write_json_artifact(tmp_path, folder / "histories.json", {"MLP": {"loss": [1.0]}})
    return tmp_path, models


def test_intact_cached_models_are_reused(cached_models):
    run, models = cached_models
    trained = training.train(SETTINGS, run, None, 0, SEEDS)  # no dataset: nothing is trained
    assert trained["histories"] == {"MLP": {"loss": [1.0]}}
    for name, model in models.items():
        loaded = trained["models"][name].state_dict()
        assert loaded.keys() == model.state_dict().keys()
        assert all(torch.equal(loaded[k], v) for k, v in model.state_dict().items()), name


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_a_corrupt_cached_model_is_an_error_naming_it(cached_models, damage):
    run, _ = cached_models
    path = run / "models" / "seed0" / "RSNN.pt"
    data = bytearray(path.read_bytes())
    if damage == "flip":  # torch does not check the zip's CRC: it would load this silently
        data[len(data) // 2] ^= 0x01
    else:
        del data[len(data) // 2:]
    path.write_bytes(bytes(data))
    message = f"{re.escape(str(path))} is corrupt.*delete it.*--force"
    with pytest.raises(ArtifactError, match=message):
        training.train(SETTINGS, run, None, 0, SEEDS)


def test_malformed_cached_rollouts_are_an_error_naming_them(tmp_path):
    path = tmp_path / "evaluation" / "seed0" / "MLP.json"
    write_json_artifact(tmp_path, path, {"rollouts": []})
    path.write_text('{"rollouts": [')  # was a bare JSONDecodeError
    with pytest.raises(ArtifactError, match=f"{re.escape(str(path))} is corrupt"):
        evaluation.evaluate_seed(SETTINGS, tmp_path, {}, None, 0, SEEDS, progress=False)
