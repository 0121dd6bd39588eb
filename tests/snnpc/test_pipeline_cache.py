"""The pipeline's cached models and rollouts: reused when intact, an error naming them when not.

The models are untrained (built and saved in a second), which is all the cache needs.
"""

import pickle
import re
from concurrent.futures import Executor, Future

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
        training.save_model(model, tmp_path, folder / f"{name}.pt", SETTINGS)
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


class HeldExecutor(Executor):
    """An executor that runs nothing: it keeps each task's future for the test to settle.

    With ``first_error``, the first task's future fails with it as it is submitted.
    """

    def __init__(self, first_error: BaseException | None = None):
        self.futures: list[Future] = []
        self.tasks: list[tuple] = []
        self.first_error = first_error

    def submit(self, fn, /, *args, **kwargs):
        future: Future = Future()
        if self.first_error is not None and not self.futures:
            future.set_exception(self.first_error)
        self.futures.append(future)
        self.tasks.append(args[0])
        return future


def test_only_the_seeds_the_run_folder_lacks_are_submitted(cached_models):
    # Seed 0 is cached; seeds 1-3 go to the executor, each as one task of its own.
    run, models = cached_models
    settings = pipeline.Settings.quick(n_seeds=4)
    executor = HeldExecutor()
    seeds = training.train_seeds(settings, run, None, pipeline.Seeds.from_settings(settings),
                                 executor=executor, progress=False)
    r, trained, seconds = next(seeds)
    assert (r, seconds) == (0, 0.0)
    assert trained["histories"] == {"MLP": {"loss": [1.0]}}
    assert [task[2] for task in executor.tasks] == [1, 2, 3]

    def result(loss):  # what a worker hands back
        return pickle.dumps(({"models": models, "histories": {"MLP": {"loss": [loss]}}}, 12.5))

    # It is saved by the caller: seed 1 is then cached.
    executor.futures[0].set_result(result(2.0))
    assert next(seeds)[0::2] == (1, 12.5)
    assert training.load_trained(settings, run, 1)["histories"] == {"MLP": {"loss": [2.0]}}
    # Seed 3 finishes before seed 2; the caller stops: seed 2's task, not yet run, is
    # cancelled, and seed 3's models are saved all the same.
    executor.futures[2].set_result(result(3.0))
    seeds.close()
    assert executor.futures[1].cancelled()
    assert training.load_trained(settings, run, 2) is None
    assert training.load_trained(settings, run, 3)["histories"] == {"MLP": {"loss": [3.0]}}


def test_a_failed_training_task_cancels_the_others_and_is_raised(tmp_path):
    settings = pipeline.Settings.quick(n_seeds=2)
    executor = HeldExecutor(first_error=MemoryError("worker ran out of memory"))
    seeds = training.train_seeds(settings, tmp_path, None,
                                 pipeline.Seeds.from_settings(settings), executor=executor)
    with pytest.raises(MemoryError, match="worker ran out of memory"):
        next(seeds)
    assert executor.futures[1].cancelled()
    assert training.load_trained(settings, tmp_path, 0) is None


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
