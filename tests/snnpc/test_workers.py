"""Pool workers exit when their parent dies: `snnpc.workers`, and the pools of evaluation."""

import os
import pathlib
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from snnpc import pipeline
from snnpc.stages import evaluation
from snnpc.workers import POLL_INTERVAL, process_pool

ROOT = pathlib.Path(__file__).resolve().parents[2]

# Makes a pool of two workers, keeps both busy with a long task, prints their pids, waits.
PARENT = """
import multiprocessing, time
from snnpc.workers import process_pool

pool = process_pool(2)
futures = [pool.submit(time.sleep, 600) for _ in range(2)]
while len(multiprocessing.active_children()) < 2:
    time.sleep(0.01)
print(" ".join(str(p.pid) for p in multiprocessing.active_children()), flush=True)
time.sleep(600)
"""


def running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (an ended process not yet reaped)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = pathlib.Path(f"/proc/{pid}/stat")
    if not stat.parent.parent.is_dir():  # no procfs (macOS): existing is running
        return True
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_workers_exit_when_their_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    assert parent.stdout is not None
    workers = [int(pid) for pid in parent.stdout.readline().split()]
    try:
        assert len(workers) == 2 and all(running(pid) for pid in workers)
        parent.send_signal(signal.SIGKILL)  # no cleanup of any kind runs in the parent
        parent.wait(timeout=60)
        # Each worker checks its parent every POLL_INTERVAL (1 s); 15 s leaves ample time for
        # that and for a loaded machine, while an orphan of the plain executor lives forever.
        deadline = time.monotonic() + 15 * POLL_INTERVAL
        while any(running(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        alive = [pid for pid in workers if running(pid)]
        assert not alive, f"workers {alive} outlived their killed parent by 15 s"
    finally:
        parent.kill()
        parent.wait(timeout=60)
        parent.stdout.close()
        for pid in workers:
            if running(pid):
                os.kill(pid, signal.SIGKILL)


def test_workers_of_a_living_parent_keep_working():
    # Tasks that outlast several checks of the parent, on workers made by the helper.
    with process_pool(2) as pool:
        assert list(pool.map(time.sleep, [2.5 * POLL_INTERVAL] * 2)) == [None, None]
        assert list(pool.map(abs, [-1, -2, -3])) == [1, 2, 3]


def test_evaluation_runs_its_workers_in_the_watched_pool(monkeypatch):
    made = []

    def fake_pool(max_workers: int) -> ThreadPoolExecutor:
        made.append(max_workers)
        return ThreadPoolExecutor(max_workers)

    def fake_chunk(job: tuple) -> list:
        return []

    monkeypatch.setattr(evaluation, "process_pool", fake_pool)
    monkeypatch.setattr(evaluation, "_rollout_chunk", fake_chunk)
    settings = pipeline.Settings.quick()
    assert evaluation.evaluate(settings, actor=None, test_states=np.zeros((40, 12)),
                               workers=2) == []
    assert made == [2]


def test_a_failing_block_ends_the_pools_running_tasks_at_once():
    # ProcessPoolExecutor's own exit would wait the 30 s of the running task.
    start = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        with process_pool(2) as pool:
            running = pool.submit(time.sleep, 30)
            while not running.running():
                time.sleep(0.01)
            workers = list(pool._processes.values())
            raise KeyboardInterrupt
    assert time.perf_counter() - start < 15  # generous: a loaded 2-core machine
    # Polled: the pool's own thread may reap a worker while this one asks, and is_alive()
    # says True until the reaper has recorded the exit code.
    while any(worker.is_alive() for worker in workers):
        assert time.perf_counter() - start < 15, "a worker outlived the failed block"
        time.sleep(0.05)


def test_pool_workers_ignore_sigint():
    with process_pool(1) as pool:
        assert pool.submit(signal.getsignal, signal.SIGINT).result() == signal.SIG_IGN
