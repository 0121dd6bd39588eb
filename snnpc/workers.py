"""Process pools whose workers exit when the process that made them dies.

A `concurrent.futures.ProcessPoolExecutor` worker waits for tasks on a pipe that its siblings
(forked from the same parent) hold open too, so when the parent is killed (SIGKILL, the OOM
killer) nothing ever tells the workers: they stay alive, stuck, holding their memory and the
caller's output pipes. The workers of :func:`process_pool` each run a daemon thread that checks
once per `POLL_INTERVAL` (1 s) whether their parent is still there and ends the worker with
``os._exit(1)`` when it is not. It is portable (no ``prctl``): the parent counts as gone when

- ``os.getppid()`` changes (POSIX reparents an orphan to init or a subreaper, also when the
  parent of a ``forkserver`` worker, the fork server, exits after its own parent), or
- the parent's sentinel of `multiprocessing.parent_process` says it ended (a pipe that the
  parent alone holds for the ``spawn`` and ``forkserver`` start methods, the process handle
  on Windows, where ``os.getppid`` never changes).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

POLL_INTERVAL = 1.0  # seconds between two checks of the parent


class WorkerPool(ProcessPoolExecutor):
    """A `ProcessPoolExecutor` that stops its work at once when its ``with`` block fails.

    Leaving the block cancels the tasks not started. Leaving it by an exception (an error, or
    Ctrl-C's ``KeyboardInterrupt``) also ends the workers at once, where `ProcessPoolExecutor`
    would wait for every running task (minutes of iLQG) before the exception could go on;
    leaving it normally waits for the running tasks, as `ProcessPoolExecutor` does.
    """

    def __exit__(self, exc_type: Any, exc_value: Any, traceback: Any) -> bool | None:
        # Taken first: shutdown forgets the processes. ProcessPoolExecutor has no public call
        # that ends running tasks before Python 3.14.
        processes = list((self._processes or {}).values())
        if exc_type is not None:
            self.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
            for process in processes:
                process.join()
        self.shutdown(wait=True, cancel_futures=True)
        return None


def process_pool(max_workers: int) -> WorkerPool:
    """A `WorkerPool` whose workers exit within `POLL_INTERVAL` of their parent's death.

    Its workers ignore Ctrl-C (SIGINT, which a terminal sends to the whole process group): the
    parent alone is interrupted, and ends them (`WorkerPool`), so that an interrupt prints no
    worker's traceback.

    Args:
        max_workers: worker processes.
    """
    return WorkerPool(max_workers=max_workers, initializer=exit_with_parent)


def exit_with_parent(poll_interval: float = POLL_INTERVAL) -> None:
    """Ignore SIGINT, and end this process (``os._exit(1)``) once its parent is gone.

    Meant as a pool's ``initializer``, called in the worker as it starts: a daemon thread
    watches the parent; see the module docstring for how its end is noticed.

    Args:
        poll_interval: seconds between two checks of the parent.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_pid = os.getppid()
    parent = multiprocessing.parent_process()

    def watch() -> None:
        while os.getppid() == parent_pid and (parent is None or parent.is_alive()):
            time.sleep(poll_interval)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def check_parallelism(workers: int, executor: Executor | None) -> None:
    """Refuse a worker count below 1, or one above 1 beside an executor.

    Args:
        workers: processes of a pool of the caller's; 1: no pool.
        executor: the caller's executor, if any.

    Raises:
        ValueError: ``workers`` < 1, or ``workers`` > 1 with an executor.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if executor is not None and workers != 1:
        raise ValueError(f"pass either workers > 1 or an executor, not both (workers = "
                         f"{workers}, executor {type(executor).__name__})")
