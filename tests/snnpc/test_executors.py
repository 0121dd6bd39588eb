"""Any executor, end to end: `snnpc.executors`, ``reproduce --executor`` and their results.

The runs on a Dask ``LocalCluster`` and on a local Ray instance (2 processes each) must give
results bit-identical to the run in this process: the same demonstrations, the same rollouts
and the same Table 1.
"""

import json
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import Executor, Future

import numpy as np
import pytest

import gps
from snnpc import pipeline
from snnpc.cli import main
from snnpc.executors import ExecutorError, ExecutorSpec, RayExecutor, open_executor
from snnpc.stages import evaluation, training

# The quick run, with test rollouts in two groups of the evaluation (32 + 8), so that they are
# two tasks on an executor.
TEST_ROLLOUTS = evaluation.EVALUATION_BATCH + 8
QUICK = ["reproduce", "--quick", "--test-rollouts", str(TEST_ROLLOUTS), "--no-progress"]


def free_port() -> int:
    """A local TCP port that nothing listens on (just released by the OS)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def outputs(run) -> dict:
    """What must not depend on the executor: Table 1's rows, every rollout, the demos."""
    dataset = gps.DemoDataset.load(run / "demos.npz")
    return {
        "methods": json.loads((run / "results.json").read_text())["methods"],
        "rollouts": {path.name: path.read_text()
                     for path in sorted((run / "evaluation" / "seed0").glob("*.json"))},
        "demos": {key: [a.tobytes() for a in getattr(dataset, key)]
                  for key in ("observations", "actions", "action_means", "states")},
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Outputs of the quick run in this process (the CLI's default, ``--executor local``)."""
    out = tmp_path_factory.mktemp("runs") / "local"
    assert main([*QUICK, "--out", str(out)]) == 0
    return outputs(out)


def test_dask_and_ray_are_imported_only_when_used():
    # A fresh interpreter: what the command line and the pipeline load by themselves.
    code = ("import sys, snnpc.cli, snnpc.pipeline, snnpc.executors; "
            "print(' '.join(sorted(sys.modules)))")
    loaded = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                            text=True).stdout.split()
    assert not {name.split(".")[0] for name in loaded} & {"dask", "distributed", "ray"}


# -- specs and bad input -------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "spec"), [
    ("local", ExecutorSpec("local")),
    ("dask", ExecutorSpec("dask")),
    ("dask=tcp://10.0.0.5:8786", ExecutorSpec("dask", "tcp://10.0.0.5:8786")),
    ("ray", ExecutorSpec("ray")),
    ("ray=auto", ExecutorSpec("ray", "auto")),
    ("ray=ray://head:10001", ExecutorSpec("ray", "ray://head:10001")),
])
def test_specs_parse(text, spec):
    assert ExecutorSpec.parse(text) == spec


@pytest.mark.parametrize(("text", "message"), [
    ("foo", "unknown executor 'foo': expected local, dask, dask=ADDRESS, ray or ray=ADDRESS"),
    ("", "unknown executor ''"),
    ("local=4", "unknown executor 'local=4'"),
    ("Dask", "unknown executor 'Dask'"),
    ("dask=", "executor 'dask=' names no address"),
    ("ray= ", "executor 'ray= ' names no address"),
])
def test_bad_specs_are_named(text, message):
    with pytest.raises(ExecutorError, match=message):
        ExecutorSpec.parse(text)


def assert_refused(capsys, out, argv: list[str], message: str) -> None:
    """``argv`` exits with 2 and one line on stderr that holds ``message``, writing nothing."""
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err.strip().splitlines()[-1], err
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(("option", "message"), [
    (["--executor", "foo"], "snnpc reproduce: unknown executor 'foo'"),
    (["--executor", "dask="], "snnpc reproduce: executor 'dask=' names no address"),
    (["--executor", "ray", "--connect-timeout", "0"], "--connect-timeout must be > 0 s"),
    (["--executor", "dask=tcp://127.0.0.1:8786", "--workers", "2"],
     "workers = 2 is for a local pool or cluster: the Dask cluster at tcp://127.0.0.1:8786 "
     "has its own"),
])
def test_bad_executor_options_are_clear_errors(tmp_path, capsys, option, message):
    assert_refused(capsys, tmp_path / "x", ["reproduce", "--quick", *option], message)


def test_an_unreachable_dask_scheduler_is_a_clear_error_within_the_timeout(tmp_path, capsys):
    address = f"tcp://127.0.0.1:{free_port()}"
    start = time.perf_counter()
    assert_refused(capsys, tmp_path / "x",
                   ["reproduce", "--quick", "--executor", f"dask={address}",
                    "--connect-timeout", "1"],
                   f"snnpc reproduce: cannot connect to the Dask scheduler at {address} within "
                   f"1 s")
    assert time.perf_counter() - start < 30


def test_an_unreachable_ray_cluster_is_a_clear_error_within_the_timeout(tmp_path, capsys):
    # ray.init alone would retry such an address for minutes.
    address = f"127.0.0.1:{free_port()}"
    start = time.perf_counter()
    assert_refused(capsys, tmp_path / "x",
                   ["reproduce", "--quick", "--executor", f"ray={address}",
                    "--connect-timeout", "1"],
                   f"snnpc reproduce: cannot reach the Ray cluster at {address} within 1 s")
    assert time.perf_counter() - start < 30


def test_workers_and_an_executor_are_refused_together(tmp_path):
    settings = pipeline.Settings.quick()
    with open_executor(ExecutorSpec("local"), workers=2) as pool:
        with pytest.raises(ValueError, match="either workers > 1 or an executor"):
            evaluation.evaluate(settings, actor=None, test_states=np.zeros((4, 12)), workers=2,
                                executor=pool)
        with pytest.raises(ValueError, match="either workers > 1 or an executor"):
            pipeline.reproduce(settings, tmp_path / "x", workers=2, executor=pool)
    assert not (tmp_path / "x").exists()


# -- ordering --------------------------------------------------------------------------------------


class LastFirstExecutor(Executor):
    """Runs nothing until ``expected`` tasks are in, then all of them, the last one first.

    So they finish in the reverse of the order they were submitted in.
    """

    def __init__(self, expected: int) -> None:
        self.expected = expected
        self.tasks: list[tuple[Future, object, tuple]] = []
        self.finished: list[int] = []  # indices of the tasks in the order they finished

    def submit(self, fn, /, *args, **kwargs):
        future: Future = Future()
        self.tasks.append((future, fn, args))
        if len(self.tasks) == self.expected:
            threading.Thread(target=self._run_backwards, daemon=True).start()
        return future

    def _run_backwards(self) -> None:
        for index in reversed(range(len(self.tasks))):
            future, fn, args = self.tasks[index]
            future.set_result(fn(*args))
            self.finished.append(index)
            time.sleep(0.05)  # so that as_completed sees them one by one, in this order


def test_results_keep_the_order_of_the_test_states_not_of_completion():
    settings = pipeline.Settings.quick(test_rollouts=2 * evaluation.EVALUATION_BATCH + 3,
                                       max_steps=20)
    states = evaluation.test_conditions(settings, pipeline.Seeds.from_settings(settings))
    snn = training.build_models(settings, seed=0)["SNN"]
    here = evaluation.evaluate(settings, evaluation.make_actor(snn, seed=7), states)
    executor = LastFirstExecutor(expected=3)
    elsewhere = evaluation.evaluate(settings, evaluation.make_actor(snn, seed=7), states,
                                    executor=executor)
    assert executor.finished == [2, 1, 0]
    assert [r.to_dict() for r in elsewhere] == [r.to_dict() for r in here]
    assert [r.condition for r in elsewhere] == list(range(settings.test_rollouts))


# -- a local pool, Dask and Ray --------------------------------------------------------------------


@pytest.mark.slow
def test_a_run_on_a_local_pool_gives_the_same_results(reference, tmp_path):
    out = tmp_path / "pool"
    assert main([*QUICK, "--executor", "local", "--workers", "2", "--out", str(out)]) == 0
    assert outputs(out) == reference


def test_a_local_dask_cluster_opens_and_closes():
    with open_executor(ExecutorSpec("dask"), workers=2) as executor:
        futures = [executor.submit(pow, i, 2) for i in range(5)]
        assert [f.result() for f in futures] == [0, 1, 4, 9, 16]
        client = executor._client  # the Client behind Dask's executor
        assert len(client.scheduler_info()["workers"]) == 2
    assert client.status == "closed"


@pytest.mark.slow
def test_a_run_on_a_dask_cluster_gives_the_same_results(reference, tmp_path):
    # As a user would: a Client's executor, no function of snnpc but reproduce.
    from distributed import Client, LocalCluster

    out = tmp_path / "dask"
    settings = pipeline.Settings.quick(test_rollouts=TEST_ROLLOUTS)
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pipeline.reproduce(settings, out, progress=False, executor=client.get_executor())
    assert outputs(out) == reference


@pytest.mark.slow
def test_the_ray_adapter_is_an_executor():
    executor = RayExecutor(num_cpus=2)
    try:
        assert executor.submit(divmod, 7, 2).result(timeout=60) == (3, 1)
        assert executor.submit(sorted, [3, 1, 2], reverse=True).result(timeout=60) == [3, 2, 1]
        assert list(executor.map(abs, [-1, -2, -3], timeout=60)) == [1, 2, 3]
        with pytest.raises(ZeroDivisionError):
            executor.submit(divmod, 1, 0).result(timeout=60)
        # A cancelled future cancels its Ray task: the sleep ends long before its 60 s.
        import ray

        future = executor.submit(time.sleep, 60)
        ref = executor._running[future]
        # Running first: Ray's plain cancel left a running task to its end (and the test
        # passed only when the cancel beat the task's start); the adapter's forced one ends it.
        time.sleep(2.0)
        assert future.cancel()
        start = time.perf_counter()
        with pytest.raises((ray.exceptions.TaskCancelledError, ray.exceptions.RayTaskError)):
            ray.get(ref, timeout=30)
        assert time.perf_counter() - start < 30
    finally:
        executor.shutdown()
    with pytest.raises(RuntimeError, match="after shutdown"):
        executor.submit(abs, -1)
    executor.shutdown()  # a second time: nothing


@pytest.mark.slow
def test_a_run_on_a_local_ray_instance_gives_the_same_results(reference, tmp_path):
    out = tmp_path / "ray"
    assert main([*QUICK, "--executor", "ray", "--workers", "2", "--out", str(out)]) == 0
    assert outputs(out) == reference
