"""Where a sweep's runs execute: this process, a local process pool, or a Ray cluster.

Every backend runs the same function (`worker.run_payload`) on the same payloads, so a run's
row is the same bit for bit whichever ran it (the timing columns aside). `results` yields the
results as runs end, with at most `AHEAD` tasks per worker submitted beyond the one it runs (a
study of 10⁷ runs is never queued whole); `close` stops what is still queued or running
(Ctrl-C).
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
import os
import socket
from abc import ABC, abstractmethod
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any
from urllib.parse import urlsplit

from .errors import SweepError
from .worker import Payload, init_worker, run_in_worker, run_payload, run_payloads

AHEAD = 2  # tasks submitted per worker beyond the one it runs: keeps every worker busy between results
# A local pool's task is one run, or several when runs are short: each task costs the sweep's
# own process ~0.8 ms of CPU in the executor's threads and pipes (bench/bench_sweep.py), which
# on a machine with as many workers as cores is taken from the workers (5 % of a 15 ms run).
TASK_S = 0.05  # a task's target length [s], from the runs' own wall times so far
MAX_TASK_RUNS = 16
RAY_CONNECT_TIMEOUT_S = 5.0  # how long a Ray address may take to accept a TCP connection and answer [s]
# HTTP/2's client connection preface and an empty SETTINGS frame (RFC 9113 §3.4, §6.5)
H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


class WorkerLost(SweepError):
    """A worker process died (killed, out of memory): the runs in flight are lost, not recorded."""


class Backend(ABC):
    """Runs payloads; `workers` is how many at once."""

    name: str = ""
    workers: int = 1

    @abstractmethod
    def results(self, payloads: Iterator[Payload], count: int | None = None) -> Iterator[dict[str, Any]]:
        """Each payload's result (see `worker.run_payload`), in the order the runs end;
        `count`: how many payloads there are, if known (a pool's tasks shrink to one run each
        towards the end, so that no worker waits long for the last one)."""

    def close(self) -> None:  # (only the parallel backends have something to stop)
        """Stop everything still queued or running; nothing more is yielded."""


class InProcess(Backend):
    """The runs one after another in this process (`workers=0`): no processes to start; for a
    few runs, debugging, and the tests of a study's expansion."""

    name = "inline"

    def __init__(self, max_log_bytes: int | None = None) -> None:
        self.max_log_bytes = max_log_bytes
        self.workers = 1

    def results(self, payloads: Iterator[Payload], count: int | None = None) -> Iterator[dict[str, Any]]:
        for p in payloads:
            yield run_payload(p, self.max_log_bytes)


class LocalPool(Backend):
    """A pool of `workers` processes (concurrent.futures' ProcessPoolExecutor), each started
    once and reused for run after run, keeping its robots and engine module loaded
    (`worker.init_worker`). Its workers are not daemonic, so a run may start processes of its
    own. Start method "forkserver" by default: the workers fork from a server that imported
    kuka-lab once (quick to start, and no fork of this process's threads)."""

    name = "local"

    def __init__(self, workers: int, robots: list[str], max_log_bytes: int | None = None,
                 start_method: str = "forkserver") -> None:
        self.workers = workers
        self.max_log_bytes = max_log_bytes
        context = multiprocessing.get_context(start_method)
        if start_method == "forkserver":
            # numpy.random too: IK's restarts import it lazily, ~9 ms of each worker's first run
            context.set_forkserver_preload(["kuka_core.sweep.worker", "numpy.random"])
        self.executor = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=init_worker,
                                            initargs=(robots,))

    def results(self, payloads: Iterator[Payload], count: int | None = None) -> Iterator[dict[str, Any]]:
        pending: dict[Future[list[dict[str, Any]]], int] = {}  # a task → how many runs it holds
        source = iter(payloads)
        left = count  # runs not yet submitted (None: not known)
        run_s: float | None = None  # a run's wall time, a running mean over the results so far [s]
        try:
            while True:
                while len(pending) < self.workers * (1 + AHEAD):
                    chunk = list(itertools.islice(source, task_runs(run_s, left, self.workers)))
                    if not chunk:
                        break
                    if left is not None:
                        left -= len(chunk)
                    pending[self.executor.submit(run_payloads, chunk, self.max_log_bytes)] = len(chunk)
                if not pending:
                    return
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    pending.pop(future)
                    for res in future.result():
                        wall = float(res["row"].get("wall_s", 0.0))
                        run_s = wall if run_s is None else 0.8 * run_s + 0.2 * wall
                        yield res
        except BrokenProcessPool:
            raise WorkerLost(f"a worker process died; the {sum(pending.values())} runs in flight were not recorded "
                             f"(run the same command again to do them)") from None

    def close(self) -> None:
        """Cancel the queued runs and end the workers now (a run in flight is lost, not half
        recorded: only finished runs reach the journal)."""
        self.executor.shutdown(wait=False, cancel_futures=True)
        processes = getattr(self.executor, "_processes", None) or {}  # (no public handle before 3.14)
        for process in list(processes.values()):
            process.terminate()
        for process in list(processes.values()):
            process.join(timeout=5)


class RayCluster(Backend):
    """The runs as Ray tasks: on an existing cluster (`address`: "auto", "HOST:PORT" of the
    head's GCS, or "ray://HOST:PORT" for Ray Client), or on a Ray started here for the sweep
    (no address; `workers` CPUs). Every worker needs kuka-lab (same version, same compiled
    engine) installed; results travel back to this process, which alone writes the folder."""

    name = "ray"

    def __init__(self, workers: int | None, address: str | None, max_log_bytes: int | None = None) -> None:
        if address is not None and address != "auto":  # (first: a wrong address is said without ray installed)
            check_ray_address(address)
        try:
            import ray
        except ImportError:
            raise SweepError("the Ray backend needs the ray package: pip install 'kuka-lab[cluster]'") from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            try:
                if address is None:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(address=address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise SweepError(f"cannot connect to the Ray cluster at {address}: {_first_line(exc)}") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers if workers else cpus
        self.max_log_bytes = max_log_bytes
        self.task = ray.remote(num_cpus=1)(run_in_worker)
        self.pending: list[Any] = []

    def results(self, payloads: Iterator[Payload], count: int | None = None) -> Iterator[dict[str, Any]]:
        ray = self.ray
        source = iter(payloads)
        while True:
            while len(self.pending) < self.workers * (1 + AHEAD):
                p = next(source, None)
                if p is None:
                    break
                self.pending.append(self.task.remote(p, self.max_log_bytes))
            if not self.pending:
                return
            done, self.pending = ray.wait(self.pending, num_returns=1)
            try:
                yield ray.get(done[0])
            except ray.exceptions.RayError as exc:  # a worker died (WorkerCrashedError, …)
                raise WorkerLost(f"a Ray worker failed ({type(exc).__name__}); the runs in flight were not "
                                 f"recorded (run the same command again to do them)") from None

    def close(self) -> None:
        for ref in self.pending:
            with contextlib.suppress(Exception):  # (a task that has just finished cannot be cancelled: nothing to do)
                self.ray.cancel(ref, force=True)
        self.pending = []
        if self.started:
            self.ray.shutdown()


def task_runs(run_s: float | None, left: int | None, workers: int) -> int:
    """How many runs the next pool task holds: one until a run's length is known, then as many
    as fill `TASK_S` (at most `MAX_TASK_RUNS`), and never more than the runs left over the
    tasks that can be queued (`left / (workers·(1 + AHEAD))`: the last tasks are single runs,
    so that the workers end together)."""
    if run_s is None:
        return 1
    k = min(MAX_TASK_RUNS, max(1, int(TASK_S / max(run_s, 1e-6))))
    if left is not None:
        k = min(k, max(1, left // (workers * (1 + AHEAD))))
    return k


def check_ray_address(address: str) -> None:
    """SweepError unless a gRPC server (Ray's GCS or Ray Client) answers at `address` within
    RAY_CONNECT_TIMEOUT_S (ray.init itself retries for minutes against a silent address, and
    waits forever on a port where something else listens)."""
    parts = urlsplit(address if "://" in address else f"ray-gcs://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if not host or port is None:
        raise SweepError(f"--address {address!r} is not a Ray address; give HOST:PORT (the head's, e.g. "
                         f"127.0.0.1:6379), ray://HOST:10001, or auto")
    try:
        with socket.create_connection((host, port), timeout=RAY_CONNECT_TIMEOUT_S) as sock:
            # Ray's GCS and Ray Client are gRPC servers: HTTP/2, which answers a client's
            # connection preface with its own SETTINGS frame (type 4) at once. Anything else
            # that listens there (a web server, a proxy) would leave ray.init waiting forever.
            sock.settimeout(RAY_CONNECT_TIMEOUT_S)
            sock.sendall(H2_PREFACE)
            head = b""
            while len(head) < 9:
                chunk = sock.recv(9 - len(head))
                if not chunk:
                    break
                head += chunk
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc)).lower()
        raise SweepError(f"the Ray cluster at {address} does not answer ({reason}); start one with "
                         f"`ray start --head` and pass the address it prints, or leave out --address to "
                         f"start a local Ray") from None
    if len(head) < 9 or head[3] != 0x04:
        raise SweepError(f"something listens at {address} but it is not a Ray cluster (no gRPC server answers "
                         f"there); give the address `ray start --head` prints (the GCS port, 6379 by default)")


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def cpu_count() -> int:
    """The cores this process may run on (its affinity where the OS tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (macOS, Windows)
        return multiprocessing.cpu_count()


def make_backend(backend: str, workers: int | None, robots: list[str], address: str | None = None,
                 max_log_bytes: int | None = None) -> Backend:
    """"local" (workers: default every core; 0 runs in this process) or "ray"."""
    if backend == "ray":
        return RayCluster(workers, address, max_log_bytes)
    if backend != "local":
        raise SweepError(f"unknown backend {backend!r}; choose local or ray")
    if address is not None:
        raise SweepError("--address is for --backend ray (the local backend runs on this machine)")
    n = cpu_count() if workers is None else workers
    if n < 0:
        raise SweepError(f"--workers must be ≥ 1 (or 0: in this process), got {n}")
    if n == 0:
        return InProcess(max_log_bytes)
    return LocalPool(n, robots, max_log_bytes)


__all__ = ["Backend", "InProcess", "LocalPool", "RayCluster", "WorkerLost", "check_ray_address", "make_backend",
           "task_runs"]
