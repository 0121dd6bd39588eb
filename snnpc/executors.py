"""Where a run's demonstrations and evaluation rollouts run: here, a process pool, Dask or Ray.

`snnpc.pipeline.reproduce` (like `snnpc.stages.evaluation.evaluate` and
`snnpc.tasks.quadrotor.collect_demonstrations`) takes any `concurrent.futures.Executor`. This
module opens the ones that ``snnpc reproduce --executor`` names (`ExecutorSpec`):

- ``local``: a `snnpc.workers.process_pool` of ``workers`` processes, or none (the run stays in
  this process) for one worker;
- ``dask``: a Dask ``LocalCluster`` of ``workers`` processes with one thread each, closed at the
  end; ``dask=ADDRESS``: the Dask scheduler at ``ADDRESS``, through
  ``distributed.Client(ADDRESS).get_executor()``;
- ``ray``: a local Ray instance of ``workers`` CPUs, shut down at the end; ``ray=ADDRESS``: the
  Ray cluster at ``ADDRESS`` (``auto``, ``HOST:PORT`` of its head, or ``ray://HOST:PORT``).
  Ray has no stable Executor of its own, so `RayExecutor` adapts its tasks to one.

Dask and Ray are imported only when asked for (the ``dask`` and ``ray`` extras). What the
executor is never changes the results: every random draw follows from the run's seeds, each
task's inputs are fixed before it is submitted, and the results are read in the order the tasks
were submitted, not in the order they finish.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future
from concurrent.futures import wait as wait_for
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from snnpc.workers import process_pool

KINDS = ("local", "dask", "ray")
DEFAULT_CONNECT_TIMEOUT = 30.0  # seconds to reach a cluster's scheduler or head


class ExecutorError(Exception):
    """An executor that cannot be opened: a malformed spec, a missing extra, no cluster there."""


@dataclass(frozen=True)
class ExecutorSpec:
    """Which executor a run uses, as ``--executor`` names it.

    Attributes:
        kind: ``"local"``, ``"dask"`` or ``"ray"``.
        address: the cluster's scheduler (Dask) or head (Ray) to connect to; ``None``: start a
            local one of ``workers`` processes (always ``None`` for ``"local"``).
    """

    kind: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "local" and self.address is not None:
            raise ValueError(f"a local executor has no address, got {self.address!r}")

    @classmethod
    def parse(cls, text: str) -> ExecutorSpec:
        """Read ``local``, ``dask``, ``dask=ADDRESS``, ``ray`` or ``ray=ADDRESS``.

        Raises:
            ExecutorError: any other text, or an empty address.
        """
        kind, has_address, address = text.partition("=")
        if kind not in KINDS or (kind == "local" and has_address):
            raise ExecutorError(f"unknown executor {text!r}: expected local, dask, "
                                f"dask=ADDRESS, ray or ray=ADDRESS")
        if has_address and not address.strip():
            raise ExecutorError(f"executor {text!r} names no address: give {kind}=ADDRESS, or "
                                f"{kind} alone for a local cluster")
        return cls(kind, address.strip() if has_address else None)


@contextmanager
def open_executor(spec: ExecutorSpec, workers: int = 1,
                  connect_timeout: float = DEFAULT_CONNECT_TIMEOUT) -> Iterator[Executor | None]:
    """The executor that ``spec`` names, open for the ``with`` block, closed after it.

    Closing cancels the tasks not yet started and shuts down what was started here (the pool,
    the local Dask cluster, the local Ray instance); a cluster at an address keeps running.

    Args:
        spec: which executor.
        workers: processes of a local pool or cluster (1 for a cluster at an address, which
            has its own workers).
        connect_timeout: seconds to wait for the scheduler or head at ``spec.address``.

    Yields:
        The executor, or ``None`` for ``local`` with one worker: run in this process.

    Raises:
        ExecutorError: the extra that ``spec`` needs is not installed, ``workers`` is set for a
            cluster at an address, or that cluster cannot be reached within
            ``connect_timeout``.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not connect_timeout > 0:
        raise ValueError(f"connect_timeout must be > 0 s, got {connect_timeout}")
    if spec.address is not None and workers != 1:
        raise ExecutorError(f"workers = {workers} is for a local pool or cluster: the "
                            f"{spec.kind.capitalize()} cluster at {spec.address} has its own "
                            f"(leave workers at 1)")
    if spec.kind == "dask":
        with _dask_executor(spec.address, workers, connect_timeout) as executor:
            yield executor
        return
    if spec.kind == "ray":
        executor = RayExecutor(spec.address, num_cpus=workers if spec.address is None else None,
                               connect_timeout=connect_timeout)
    elif workers > 1:
        with process_pool(workers) as pool:  # an error or Ctrl-C here ends its workers at once
            yield pool
        return
    else:
        yield None
        return
    try:
        yield executor
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


@contextmanager
def _dask_executor(address: str | None, workers: int,
                   connect_timeout: float) -> Iterator[Executor]:
    """``Client(address).get_executor()``, or that of a new ``LocalCluster`` (no address)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as error:
        raise ExecutorError("the dask executor needs Dask's distributed scheduler: pip install "
                            "'snnpc[dask]'") from error
    cluster = None
    try:
        if address is None:
            try:
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            except Exception as error:  # whatever kept a worker from starting
                raise ExecutorError(f"cannot start a local Dask cluster of {workers} workers: "
                                    f"{error}") from error
        try:
            client = Client(cluster if cluster is not None else address,
                            timeout=connect_timeout)
        except Exception as error:  # malformed, unreachable or not a Dask scheduler
            where = ("the local Dask cluster" if address is None
                     else f"the Dask scheduler at {address}")
            raise ExecutorError(f"cannot connect to {where} within {connect_timeout:g} s: "
                                f"{error}") from error
        try:
            # pure=False: no hashing of every task's inputs to deduplicate them.
            yield client.get_executor(pure=False)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``: the one Ray task of `RayExecutor`, so any callable can run."""
    return fn(*args, **kwargs)


class RayExecutor(Executor):
    """A `concurrent.futures.Executor` whose calls run as Ray tasks.

    ``submit(fn, *args, **kwargs)`` is ``ray.remote(_call).remote(fn, *args, **kwargs).future()``
    (``_call`` calls ``fn``, so builtins and callable objects run too): each call is a task of
    one CPU, scheduled by Ray on the cluster, and its future is Ray's own
    `concurrent.futures.Future`, which `concurrent.futures.as_completed` and ``wait`` accept.

    Constructing it calls ``ray.init``, and `shutdown` calls ``ray.shutdown``: it owns this
    process's connection to Ray, so one exists at a time (as with ``ray.init`` itself).

    Args:
        address: the cluster to join: ``"auto"`` (the one running on this machine), its head's
            ``"HOST:PORT"`` (the GCS, 6379 by default) or ``"ray://HOST:PORT"`` (Ray Client,
            10001 by default). ``None``: start a new local instance (``address="local"``, so
            ``RAY_ADDRESS`` is not followed), without its dashboard.
        num_cpus: CPUs of the local instance, so tasks at once (``None``: this machine's); only
            without ``address``.
        connect_timeout: seconds to wait for ``HOST:PORT`` to accept a connection; checked
            before ``ray.init``, which itself retries an unreachable head for minutes.
        **init_kwargs: more arguments of ``ray.init`` (``runtime_env``, ``namespace``, ...).

    Raises:
        ExecutorError: Ray is not installed, or ``ray.init`` fails (no cluster at
            ``address``, or it did not answer within ``connect_timeout``).
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None,
                 connect_timeout: float = DEFAULT_CONNECT_TIMEOUT, **init_kwargs: Any) -> None:
        try:
            import ray
        except ImportError as error:
            raise ExecutorError("the ray executor needs Ray: pip install 'snnpc[ray]'") from error
        if address is not None and num_cpus is not None:
            raise ValueError(f"num_cpus sizes a local Ray instance; the cluster at {address} "
                             f"has its own CPUs")
        if address is not None:
            _check_reachable(address, connect_timeout)
        try:
            if address is None:
                ray.init(address="local", num_cpus=num_cpus,
                         **{"include_dashboard": False, **init_kwargs})
            else:
                ray.init(address=address, **init_kwargs)
        except Exception as error:  # malformed address, no cluster, version mismatch, ...
            where = "a local Ray instance" if address is None else f"the Ray cluster at {address}"
            raise ExecutorError(f"cannot start or join {where}: {error}") from error
        self._ray = ray
        self._task = ray.remote(_call)
        self._lock = threading.Lock()
        self._running: dict[Future, Any] = {}  # future -> its ObjectRef, until done
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        """Run ``fn(*args, **kwargs)`` as a Ray task.

        ``fn`` and the arguments are pickled (cloudpickle; a module's function by name, so the
        workers need the module installed).

        Returns:
            The task's future.

        Raises:
            RuntimeError: after `shutdown`.
        """
        with self._lock:
            if self._shutdown:
                raise RuntimeError("cannot schedule new futures after shutdown")
            ref = self._task.remote(fn, *args, **kwargs)
            future: Future = ref.future()
            self._running[future] = ref
        future.add_done_callback(self._forget)
        return future

    def _forget(self, future: Future) -> None:
        """Drop a finished task; one whose future was cancelled is cancelled in Ray too.

        (``Future.cancel`` alone only marks Ray's future, and the task would run on.) With
        ``force=True``: Ray's plain cancel did not stop a running task here (a ``time.sleep``
        ran on to its end), so a running task's worker is ended, and Ray starts another.
        """
        with self._lock:
            ref = self._running.pop(future, None)
        if ref is not None and future.cancelled():
            self._ray.cancel(ref, force=True)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop accepting tasks, then disconnect from Ray (``ray.shutdown``).

        A local instance ends with it; a cluster keeps running. Safe to call more than once.

        Args:
            wait: first wait for the submitted tasks to finish.
            cancel_futures: first cancel the tasks not finished (``ray.cancel(force=True)``:
                a task not started never starts; a running one's worker is ended).
        """
        with self._lock:
            if self._shutdown:
                return
            self._shutdown = True
            running = dict(self._running)
        if cancel_futures:
            for ref in running.values():
                self._ray.cancel(ref, force=True)
        if wait:
            wait_for(list(running))  # a cancelled task's future ends with Ray's error
        self._ray.shutdown()


def _check_reachable(address: str, timeout: float) -> None:
    """Whether ``[ray://]HOST:PORT`` accepts a TCP connection within ``timeout`` seconds.

    Other addresses (``auto``) are left to ``ray.init``.

    Raises:
        ExecutorError: nothing accepts a connection there in time.
    """
    host, has_port, port = address.removeprefix("ray://").rpartition(":")
    if not (has_port and host and port.isdigit()):
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as error:
        raise ExecutorError(f"cannot reach the Ray cluster at {address} within {timeout:g} s: "
                            f"{error}") from error
