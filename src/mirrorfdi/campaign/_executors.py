"""Where a campaign's chunks run: in this process, in processes on this machine, or as Ray
tasks on a local instance or a cluster.

An executor maps a picklable ``task(item) -> result`` over items and yields ``(item,
outcome)`` as the tasks finish, in any order; ``outcome`` is the result, or the exception the
task raised (returned, not raised, so that the caller can store what finished before it
stops). At most ``workers`` tasks are in flight: `Executor.stop` then lets them finish and
submits no more, which is how a campaign fails cleanly after an error.

Nothing here knows what a chunk is; `mirrorfdi.campaign.run_chunks` drives an executor.
"""

import functools
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

from .._core.compilation import configure_process
from .._core.cores import usable_cores
from .._core.errors import ConfigurationError


class Executor(Protocol):
    name: str
    workers: int

    def map_unordered(self, task: Callable, items: Iterable) -> Iterator[tuple[Any, Any]]: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


class LocalExecutor:
    """Tasks in this process (``workers=1``, with its own JAX settings), or in ``workers``
    spawned processes on this machine, each set up by `configure_process` (float64, the
    compilation cache). A worker process that dies fails the campaign; stored chunks are
    kept and the same command resumes."""

    name = "local"

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}.")
        self.workers = workers
        self._stopped = False
        self._pool = None

    def map_unordered(self, task, items):
        self._stopped = False
        items = list(items)
        if self.workers == 1:
            for item in items:
                if self._stopped:
                    return
                try:
                    yield item, task(item)
                except Exception as err:  # noqa: BLE001 - handed to the caller, who raises
                    yield item, err
            return
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        if self._pool is None:
            # spawn, not fork: a forked JAX runtime can deadlock
            context = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=configure_process
            )

        def finished(futures):
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in done:
                err = future.exception()
                yield future, (future.result() if err is None else err)

        submit = functools.partial(self._pool.submit, task)
        yield from _in_flight(items, self.workers, submit, finished, lambda: self._stopped)

    def stop(self):
        self._stopped = True

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


_END = object()


def _in_flight(items, limit: int, submit, finished, stopped):
    """``(item, outcome)`` of ``submit(item)`` for each item, at most ``limit`` in flight;
    ``finished(handles)`` yields ``(handle, outcome)`` of some that are done. Once
    ``stopped()``, nothing more is submitted and those in flight are drained."""
    pending, flying = iter(items), {}
    while True:
        while not stopped() and len(flying) < limit:
            item = next(pending, _END)
            if item is _END:
                break
            flying[submit(item)] = item
        if not flying:
            return
        for handle, outcome in finished(list(flying)):
            yield flying.pop(handle), outcome


class RayExecutor:
    """Each task a Ray task. With no ``address`` a local Ray instance is started, sized to
    ``workers`` CPUs (default: the cores this process may use, `usable_cores`) and bound to
    the loopback interface only; with ``address`` (``host:port``, or ``auto``) the driver
    joins that cluster, whose nodes must have mirrorfdi installed. A task whose worker
    process dies (killed, out of memory, a node lost) is run again, up to ``max_retries``
    times; an exception the task raises is not retried, it is the task's outcome. ``env``:
    environment variables set in every worker (a local instance's workers inherit the
    driver's anyway)."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        *,
        max_retries: int = 3,
        env: dict[str, str] | None = None,
    ):
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}.")
        if address is None:
            # a local instance: every service listens on 127.0.0.1, none on the network.
            # Read by Ray when it is first imported.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        try:
            import ray
        except ImportError as err:
            raise ConfigurationError(
                "--executor ray needs Ray: install mirrorfdi with its ray extra "
                "(pip install -e '.[ray]'; `make venv` does)."
            ) from err
        self._ray = ray
        self._own = not ray.is_initialized()
        if self._own:
            options = dict(
                include_dashboard=False,
                logging_level="warning",
                log_to_driver=False,
                runtime_env={"env_vars": dict(env or {})},
            )
            with warnings.catch_warnings():
                # Ray starts its services with subprocess and a preexec_fn, which runs the
                # fork hooks: JAX's warns of a fork with its threads running, but each child
                # runs exec at once and never reaches JAX
                warnings.filterwarnings(
                    "ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning
                )
                if address is None:
                    ray.init(num_cpus=workers or usable_cores(), **options)
                else:
                    ray.init(address=address, **options)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = min(workers, cpus) if workers else cpus
        self._remote = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(
            campaign_task
        )
        self._stopped = False

    def map_unordered(self, task, items):
        ray = self._ray
        self._stopped = False
        task_ref = ray.put(task)  # shipped once, not once per item

        def finished(refs):
            done, _ = ray.wait(refs, num_returns=1)
            for ref in done:
                try:
                    yield ref, ray.get(ref)
                except ray.exceptions.RayTaskError as err:
                    yield ref, err.as_instanceof_cause()
                except ray.exceptions.RayError as err:  # retries exhausted, node lost
                    yield ref, err

        submit = functools.partial(self._remote.remote, task_ref)
        yield from _in_flight(items, self.workers, submit, finished, lambda: self._stopped)

    def stop(self):
        self._stopped = True

    def close(self):
        if self._own and self._ray.is_initialized():
            self._ray.shutdown()


def campaign_task(task, item):
    # the name Ray gives the worker process while it runs one: ``ray::campaign_task``
    configure_process()  # a fresh worker starts in JAX's 32-bit mode
    return task(item)


def executor(
    name: str = "local",
    *,
    workers: int | None = None,
    address: str | None = None,
    env: dict[str, str] | None = None,
) -> Executor:
    """The executor called ``name`` (``"local"`` or ``"ray"``)."""
    if name == "local":
        if address is not None:
            raise ValueError("--address joins a Ray cluster: it needs --executor ray.")
        return LocalExecutor(workers or 1)
    if name == "ray":
        return RayExecutor(address, workers, env=env)
    raise ValueError(f"unknown executor {name!r}: expected local or ray.")
