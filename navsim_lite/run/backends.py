"""Execution backends: one interface to run part tasks on this process, a local process pool or a
Ray cluster (docs/runs.md).

``with get_backend(name, workers=N) as b: for result in b.map_unordered(fn, tasks, init, args)``
calls ``init(*args)`` once per worker (engine set-up), then ``fn(task)`` for each task, and yields
the results in completion order (dynamic scheduling: a free worker takes the next task). At most
``window`` tasks are in flight, so the task iterator (which reads clips) is consumed lazily and
memory stays bounded. ``fn`` and ``init`` must be importable module-level functions; ``fn``
should catch its own exceptions and return them as data (see ``worker.score_part``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from navsim_lite.errors import RunError
from navsim_lite.run.allocator import keep_freed_memory

BACKENDS = ("serial", "process", "ray")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def start_method() -> str:
    """'forkserver' where available (Linux, macOS), else 'spawn'. Never 'fork': the parent holds
    pyarrow and BLAS thread pools, and forking a multi-threaded process can deadlock the child
    (Python 3.12 warns about it; 3.14 makes forkserver the Linux default). The fork server
    preloads numpy/pyarrow/navsim_lite once, so each worker starts in milliseconds."""
    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


WATCHDOG_INTERVAL_S = 0.5


def _proc_start(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot, from /proc), None where
    /proc is not available; "" when the process is gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return ""
    except OSError:
        return None
    return "" if fields[0] in ("Z", "X") else fields[19]


def _alive(pid: int, start: str | None) -> bool:
    if start is not None:
        return _proc_start(pid) == start  # same pid and start time: not a recycled pid
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _watch_coordinator(pid: int, start: str | None) -> None:
    """Worker-side thread: exit the worker as soon as the coordinator is gone (killed with
    SIGKILL, it cannot shut its pool down), so no idle worker — and, once they are all gone,
    no resource tracker — outlives it."""
    while _alive(pid, start):
        time.sleep(WATCHDOG_INTERVAL_S)
    os._exit(3)


def _worker_bootstrap(init: Callable, args: tuple, coordinator: tuple | None = None) -> None:
    # Ctrl-C reaches every process of the terminal's group: the coordinator alone handles it
    # (one clean "interrupted ... rerun to resume"); a worker finishes its part, then exits.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if coordinator is not None:
        threading.Thread(target=_watch_coordinator, args=coordinator, daemon=True,
                         name="navsim-lite-watchdog").start()
    try:
        import pyarrow as pa

        pa.set_cpu_count(1)  # one scoring process per core: no nested thread pools
    except Exception:  # pragma: no cover - best effort
        pass
    keep_freed_memory()  # a process of ours: freed memory is reused, not faulted in again
    init(*args)


class Backend:
    name = "base"

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))

    @property
    def window(self) -> int:
        return 2 * self.workers

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass

    def map_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any], init: Callable,
                      init_args: tuple) -> Iterator[Any]:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"backend": self.name, "workers": self.workers}


def forkserver_preload(init_args: tuple) -> list[str]:
    """Modules the fork server imports before it forks any worker: the pipeline, and for a
    fast-engine run (``init_args[0]``, the engine name) :mod:`navsim_lite.engines.fast.preload`,
    which loads the compiled kernels once so that no worker loads them itself (docs/runs.md).
    Only the first pool of a process starts the fork server, so only its list counts."""
    mods = ["navsim_lite.run.pipeline"]
    if init_args and init_args[0] == "fast":
        mods.append("navsim_lite.engines.fast.preload")
    return mods


class SerialBackend(Backend):
    """In this process, one task after the other: deterministic, for debugging and tiny runs."""

    name = "serial"

    def __init__(self, workers: int = 1) -> None:
        super().__init__(1)

    def map_unordered(self, fn, tasks, init, init_args):
        init(*init_args)
        for t in tasks:
            yield fn(t)


class ProcessBackend(Backend):
    """A stdlib process pool (``ProcessPoolExecutor`` with an explicit start method, see
    :func:`start_method`); a worker that dies (killed, out of memory, segfault) fails the run
    loudly instead of hanging."""

    name = "process"

    def __init__(self, workers: int, method: str | None = None,
                 max_tasks_per_child: int | None = None) -> None:
        super().__init__(workers)
        self.method = method or start_method()
        self.max_tasks_per_child = max_tasks_per_child
        self._pool: ProcessPoolExecutor | None = None

    def map_unordered(self, fn, tasks, init, init_args):
        for var in _THREAD_VARS:  # inherited by the workers (read when numpy/BLAS load)
            os.environ.setdefault(var, "1")
        ctx = mp.get_context(self.method)
        coordinator = (os.getpid(), _proc_start(os.getpid()) or None)
        if self.method == "forkserver":
            ctx.set_forkserver_preload(forkserver_preload(init_args))
        kw = {}
        if self.max_tasks_per_child and sys.version_info >= (3, 11):
            kw["max_tasks_per_child"] = self.max_tasks_per_child
        self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx,
                                         initializer=_worker_bootstrap,
                                         initargs=(init, init_args, coordinator), **kw)
        pending = set()
        it = iter(tasks)
        exhausted = False
        try:
            while True:
                while not exhausted and len(pending) < self.window:
                    t = next(it, None)
                    if t is None:
                        exhausted = True
                        break
                    pending.add(self._pool.submit(fn, t))
                if not pending:
                    return
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    try:
                        yield f.result()
                    except BrokenProcessPool:
                        raise RunError("a worker process died (killed or out of memory?); "
                                       "finished parts are kept, rerun to resume") from None
        finally:
            for f in pending:
                f.cancel()
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def describe(self) -> dict:
        return {**super().describe(), "start_method": self.method}


class RayBackend(Backend):
    """Ray actors (one engine set-up each, ``num_cpus=1``), fed dynamically with ``ray.wait``.
    ``address=None`` starts a local Ray bound to 127.0.0.1 without a dashboard; otherwise
    ``ray.init(address=...)`` joins a cluster (``auto`` or ``ray://host:10001``); the data and
    the output folder must then be on a file system every node sees."""

    name = "ray"

    def __init__(self, workers: int | None, address: str | None = None) -> None:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise RunError("--backend ray needs Ray: pip install 'navsim-lite[ray]'") from None
        super().__init__(workers or (1 if address else default_workers()))
        self._auto_workers = workers is None and address is not None
        self.address = address
        self._started = False

    def _init(self):
        import ray

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if not ray.is_initialized():
            try:
                if self.address:
                    ray.init(address=self.address, log_to_driver=False)
                else:
                    ray.init(address="local", num_cpus=self.workers, include_dashboard=False,
                             _node_ip_address="127.0.0.1",
                             object_store_memory=200 * 1024 ** 2, log_to_driver=False)
            except Exception as exc:  # unreachable cluster, no shared memory, ...
                where = self.address or "a local Ray on 127.0.0.1"
                raise RunError(f"could not start or join {where}: "
                               f"{type(exc).__name__}: {exc}") from None
            self._started = True
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        if self._auto_workers:
            self.workers = cpus
        elif self.workers > cpus:  # actors beyond the CPUs would wait forever with their parts
            print(f"navsim-lite: warning: --workers {self.workers} > {cpus} CPUs in the Ray "
                  f"cluster; using {cpus} actors", file=sys.stderr)
            self.workers = cpus
        return ray

    def map_unordered(self, fn, tasks, init, init_args):
        ray = self._init()

        @ray.remote(num_cpus=1)
        class _Worker:
            def __init__(self, init, init_args):
                # an error here would kill the actor and reach the coordinator only as
                # ActorDiedError: keep it, and raise it from the first task instead
                self.error: BaseException | None = None
                try:
                    _worker_bootstrap(init, init_args)
                except Exception as exc:
                    self.error = exc

            def run(self, fn, task):
                if self.error is not None:
                    raise self.error
                return fn(task)

        actors = [_Worker.remote(init, init_args) for _ in range(self.workers)]
        free = list(actors)
        busy: dict = {}
        it = iter(tasks)
        exhausted = False
        try:
            while True:
                while not exhausted and free:
                    t = next(it, None)
                    if t is None:
                        exhausted = True
                        break
                    a = free.pop()
                    busy[a.run.remote(fn, t)] = a
                if not busy:
                    return
                done, _ = ray.wait(list(busy), num_returns=1)
                for ref in done:
                    free.append(busy.pop(ref))
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:  # the worker's own error
                        cause = getattr(exc, "cause", None)
                        if isinstance(cause, Exception):
                            raise cause from None
                        raise RunError(f"a Ray worker failed: {exc}") from None
                    except ray.exceptions.RayActorError as exc:
                        raise RunError(f"a Ray worker died ({exc.__class__.__name__}: "
                                       f"{_first_line(exc)}); finished parts are kept, rerun "
                                       f"to resume") from None
                    yield result
        finally:
            for a in actors:
                ray.kill(a)

    def close(self) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False

    def describe(self) -> dict:
        return {**super().describe(), "address": self.address or "local"}


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else "no message"


def worker_paths(backend: str | Backend, *paths: str | os.PathLike | None) -> tuple:
    """The run's paths as its workers must see them: absolute for Ray, whose workers start in
    another working directory (on a cluster, on another node); as given otherwise (they are
    recorded as given)."""
    if getattr(backend, "name", backend) != "ray":
        return paths
    return tuple(None if p is None else os.path.abspath(p) for p in paths)


FILE_OPTIONS = ("vehicle_info", "clips", "map")  # reader options naming a file


def worker_options(backend: str | Backend, options: dict | None) -> dict | None:
    """The reader options with the files they name as :func:`worker_paths` gives them."""
    if not options:
        return options
    return {k: worker_paths(backend, v)[0] if k in FILE_OPTIONS and isinstance(v, str) else v
            for k, v in options.items()}


def get_backend(name: str, workers: int | None = None, *,
                ray_address: str | None = None) -> Backend:
    if name == "serial":
        return SerialBackend()
    if name == "process":
        return ProcessBackend(workers or default_workers())
    if name == "ray":
        return RayBackend(workers, ray_address)
    raise RunError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")
