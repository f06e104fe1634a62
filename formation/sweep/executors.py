"""Where a sweep's cells run: threads of this process, a Dask cluster or a Ray cluster.

Every executor runs :func:`formation.sweep.task.run_spec` once per cell and yields the rows as
they finish; ``stop()`` asks the running cells to stop (their runs get SIGINT) and drops the
cells not started. Without an address Dask and Ray start embedded on this machine; with one
(``--address``), the cells run on that cluster. A cell needs as many ``processes`` as its run
has: a Dask worker started with ``--resources processes=N`` (or a Ray node with that custom
resource) runs the cells that fit in N at once; a cluster without the resource runs one cell
per worker thread (Dask) or CPU (Ray).
"""

from __future__ import annotations

import logging
import os
import threading
import uuid
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

from formation.overrides import CliError
from formation.sweep.task import INTERRUPTED, RunSpec, run_spec

log = logging.getLogger("formation.sweep")

RESOURCE = "processes"  # the resource a cell asks of a worker: its run's process count
DRAIN = 60.0  # [s wall] for the stopped cells to come back


def _failed(spec: RunSpec, error: BaseException) -> dict:
    return {
        "name": spec.name,
        "seed": spec.seed,
        "exit": -1,
        "summary": False,
        "failure": f"task failed: {type(error).__name__}: {error}",
    }


class LocalExecutor:
    """Threads of this process, ``jobs`` runs at a time."""

    label = "local"

    def __init__(self, jobs: int) -> None:
        self.jobs = jobs
        self._stop = threading.Event()
        self._pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="sweep")
        self._futures: dict = {}
        self._yielded: set = set()  # futures whose result results() gave already

    def describe(self) -> str:
        return f"local, {self.jobs} at a time"

    def submit(self, specs: list[RunSpec]) -> None:
        for s in specs:
            self._futures[self._pool.submit(run_spec, s, self._stop.is_set)] = s

    def results(self, timeout: float | None = None) -> Iterator[dict]:
        # each cell once: a second call (the drain after Ctrl-C) skips what was yielded already
        pending = set(self._futures) - self._yielded
        while pending:
            done, pending = wait(pending, timeout=timeout, return_when=FIRST_COMPLETED)
            if not done:
                return
            for f in done:
                self._yielded.add(f)
                if f.cancelled():
                    continue
                exc = f.exception()
                yield _failed(self._futures[f], exc) if exc else f.result()

    def stop(self) -> None:
        self._stop.set()
        for f in self._futures:
            f.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _dask_task(spec: RunSpec, event_name: str) -> dict:
    """A cell on a Dask worker; it stops when the sweep sets the distributed Event."""
    from distributed import Event

    stop = Event(event_name)
    return run_spec(spec, lambda: stop.is_set())


class DaskExecutor:
    """A Dask cluster: ``address`` (a scheduler), or a LocalCluster embedded in this process."""

    label = "dask"

    def __init__(self, address: str | None, jobs: int, procs: int) -> None:
        try:
            from distributed import Client, Event, LocalCluster
        except ImportError:
            raise CliError(
                "--executor dask: Dask is not installed (pip install 'formation-zenoh[cluster]')"
            ) from None
        for name in ("distributed", "bokeh", "tornado"):  # their INFO lines are not the sweep's
            logging.getLogger(name).setLevel(logging.WARNING)
        self._cluster = None
        if address is None:
            # Threads, not processes: the tasks only wait on their runs (subprocesses), and
            # worker processes would take a terminal's Ctrl-C for their own.
            self._cluster = LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=False,
                protocol="tcp://",
                host="127.0.0.1",
                dashboard_address=None,
                resources={RESOURCE: procs},
            )
            address = self._cluster.scheduler_address
        try:
            self.client = Client(address, timeout="10s")
        except (OSError, TimeoutError) as e:
            if self._cluster is not None:
                self._cluster.close()
            raise CliError(f"--address {address}: no Dask scheduler answers ({e})") from None
        self.address = address
        self._event_name = f"formation-sweep-stop-{uuid.uuid4().hex}"
        self._event = Event(self._event_name, client=self.client)
        workers = self.client.scheduler_info().get("workers", {})
        self._sized = bool(workers) and all(
            RESOURCE in (w.get("resources") or {}) for w in workers.values()
        )
        if not workers:
            log.warning("the Dask scheduler at %s has no worker yet: cells wait for one", address)
        elif not self._sized:
            log.warning("Dask workers without a %r resource: one cell per worker thread", RESOURCE)
        self._futures: dict = {}
        self._yielded: set = set()  # keys of the futures results() gave already

    def describe(self) -> str:
        where = "embedded" if self._cluster is not None else self.address
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"dask {where}, {n} worker(s)"

    def submit(self, specs: list[RunSpec]) -> None:
        for s in specs:
            f = self.client.submit(
                _dask_task,
                s,
                self._event_name,
                key=f"{s.name}-{uuid.uuid4().hex[:8]}",
                pure=False,
                resources={RESOURCE: s.procs} if self._sized else None,
            )
            self._futures[f] = s

    def results(self, timeout: float | None = None) -> Iterator[dict]:
        from distributed import as_completed

        try:
            left = [f for f in self._futures if f.key not in self._yielded]  # each cell once
            for f in as_completed(left, timeout=timeout):
                self._yielded.add(f.key)
                if f.status == "cancelled":
                    continue
                try:
                    yield f.result()
                except Exception as e:  # the task raised on its worker: a failed cell
                    yield _failed(self._futures[f], e)
        except TimeoutError:
            return

    def stop(self) -> None:
        self._event.set()
        for f in self._futures:
            if f.status == "pending":
                f.cancel()

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def _ray_task(spec: RunSpec) -> dict:
    return run_spec(spec)


class RayExecutor:
    """A Ray cluster: ``address`` (a head), or Ray started on this machine with ``jobs`` CPUs."""

    label = "ray"

    def __init__(self, address: str | None, jobs: int, procs: int) -> None:
        try:
            import ray
        except ImportError:
            raise CliError(
                "--executor ray: Ray is not installed (pip install 'formation-zenoh[cluster]')"
            ) from None
        self.ray = ray
        # Ray leaves a task's child processes behind unless told (ray #42913, #26118); the task
        # kills its run's group itself, this covers a worker that dies first.
        os.environ.setdefault("RAY_kill_child_processes_on_worker_exit_with_raylet_subreaper", "1")
        if address is None:
            ray.init(
                num_cpus=jobs,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
                resources={RESOURCE: jobs * procs},
            )
        else:
            try:
                ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise CliError(f"--address {address}: no Ray cluster answers ({e})") from None
        self.address = address
        self._sized = RESOURCE in ray.cluster_resources()
        self._remote = ray.remote(max_retries=0)(_ray_task)
        self._refs: dict = {}
        self._yielded: set = set()  # refs results() gave already
        self._stopping = False

    def describe(self) -> str:
        cpus = int(self.ray.cluster_resources().get("CPU", 0))
        return f"ray {'embedded' if self.address is None else self.address}, {cpus} CPU(s)"

    def submit(self, specs: list[RunSpec]) -> None:
        for s in specs:
            opts = {"num_cpus": 1}
            if self._sized:
                opts["resources"] = {RESOURCE: s.procs}
            self._refs[self._remote.options(**opts).remote(s)] = s

    def results(self, timeout: float | None = None) -> Iterator[dict]:
        ray = self.ray
        pending = [r for r in self._refs if r not in self._yielded]  # each cell once
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=timeout)
            if not done:
                return
            for ref in done:
                self._yielded.add(ref)
                try:
                    yield ray.get(ref)
                except ray.exceptions.TaskCancelledError:
                    continue
                except ray.exceptions.RayError as e:
                    spec = self._refs[ref]
                    # a task stopped by cancel(), or whose worker the same Ctrl-C ended
                    if self._stopping or "KeyboardInterrupt" in str(e):
                        yield {"name": spec.name, "seed": spec.seed, "exit": INTERRUPTED}
                    else:
                        yield _failed(spec, e)

    def stop(self) -> None:
        self._stopping = True
        for ref in self._refs:
            self.ray.cancel(ref, force=False)  # a running task gets KeyboardInterrupt

    def close(self) -> None:
        self.ray.shutdown()


def make(kind: str, address: str | None, jobs: int, procs: int):
    if kind == "local":
        if address is not None:
            raise CliError("--address: only with --executor dask or ray")
        return LocalExecutor(jobs)
    if kind == "dask":
        return DaskExecutor(address, jobs, procs)
    return RayExecutor(address, jobs, procs)
