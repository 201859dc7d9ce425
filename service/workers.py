"""Bounded inference: a thread pool off the event loop, an admission counter, time limits.

Every CPU-bound route (``POST /grasps`` now, ``POST /reconstruct`` later) goes through one
:class:`WorkerPool`::

    async with pool.reserve() as ticket:        # 503 + Retry-After when full
        body = await read_body(...)             # only admitted requests buffer a body
        result = await ticket.run(job, ...)     # in a worker thread, time-limited (504)

Why threads and not processes: torch and numpy release the GIL inside their kernels, so
``GF_WORKERS`` threads run inference in parallel while sharing one copy of every loaded
network and hand model (processes would hold one copy each and pickle every mesh back).
Each worker thread calls ``torch.set_num_threads(GF_TORCH_THREADS)`` once, and
``workers × torch_threads ≤ CPUs`` is enforced by the settings.

Admission: at most ``workers + queue`` requests are admitted (running or waiting); the next
one is refused at once with :class:`QueueFull` (503, ``Retry-After``) before its body is
read, so memory is bounded by ``(workers + queue) × GF_MAX_UPLOAD_MB``.

Time limit: ``ticket.run`` waits at most the request's remaining time (``GF_TIMEOUT_S``
from admission). On time-out a job still waiting for a worker is cancelled and frees its
slot at once; a job already running cannot be killed (Python threads cannot be), so it is
told to stop (``job_cancelled()`` is checked between stages), its result is discarded, and
its slot stays taken until it returns. The slot count therefore never under-reports the
work actually running: a burst of time-outs makes the service answer 503, never overload.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

T = TypeVar("T")

_local = threading.local()


class QueueFull(Exception):
    """All worker and queue slots are taken; retry after ``retry_after_s`` seconds."""

    def __init__(self, retry_after_s: int) -> None:
        super().__init__(f"server busy, retry after {retry_after_s} s")
        self.retry_after_s = retry_after_s


class JobTimeout(Exception):
    """The request ran past its time limit."""

    def __init__(self, limit_s: float) -> None:
        super().__init__(f"request exceeded the {limit_s:g} s time limit")
        self.limit_s = limit_s


class JobCancelled(Exception):
    """Raised inside a job whose request has already timed out."""


def job_cancelled() -> bool:
    """True inside a worker job whose request timed out (check between stages)."""
    event = getattr(_local, "cancel", None)
    return bool(event is not None and event.is_set())


def raise_if_cancelled() -> None:
    """Stop a job whose request timed out (raises :class:`JobCancelled`)."""
    if job_cancelled():
        raise JobCancelled("request timed out")


class WorkerPool:
    """``workers`` inference threads plus a bounded admission counter.

    Parameters
    ----------
    workers : int
        Worker threads.
    torch_threads : int
        ``torch.set_num_threads`` in each worker.
    queue_size : int
        Admitted requests that may wait beyond the ``workers`` running ones.
    timeout_s : float
        Per-request time limit, counted from admission.
    on_change : callable, optional
        Called with ``(running, waiting)`` whenever either changes (metrics gauges).
    """

    def __init__(self, workers: int, torch_threads: int, queue_size: int, timeout_s: float,
                 on_change: Callable[[int, int], None] | None = None) -> None:
        self.workers = workers
        self.torch_threads = torch_threads
        self.queue_size = queue_size
        self.timeout_s = timeout_s
        self._on_change = on_change
        self._lock = threading.Lock()
        self._admitted = 0
        self._running = 0
        self.max_admitted = 0  # high-water mark, for tests and /readyz
        self._mean_job_s = 1.0
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Start the worker threads (each sets its torch thread count first)."""
        if self._executor is not None:
            return
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=self.workers, thread_name_prefix="gf-worker",
            initializer=_init_worker, initargs=(self.torch_threads,))
        # Threads start lazily; start them all now so /readyz means "workers up".
        list(self._executor.map(_noop, range(self.workers)))

    async def run_setup(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` on a worker thread, outside the queue (start-up work).

        Loading the models on a worker thread, not a helper thread, keeps torch's OpenMP
        thread teams to one per worker: with a second team alive (the loader's), the same
        grasp ran 1.5-1.9x slower on the worker on this 2-core machine (decode 0.55-0.66
        -> 0.83-1.2 s, fit 0.61-0.67 -> 0.92-1.03 s), and as fast as on the main thread when
        loading and inference shared one thread.
        """
        if self._executor is None:
            raise RuntimeError("the worker pool is not started")
        return await asyncio.wrap_future(self._executor.submit(fn, *args))

    def shutdown(self) -> None:
        """Cancel waiting jobs and wait for the running ones."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    @property
    def started(self) -> bool:
        return self._executor is not None

    @property
    def capacity(self) -> int:
        return self.workers + self.queue_size

    @property
    def running(self) -> int:
        return self._running

    @property
    def waiting(self) -> int:
        return max(0, self._admitted - self._running)

    # -- admission ---------------------------------------------------------------------------
    @contextlib.asynccontextmanager
    async def reserve(self) -> AsyncIterator[Ticket]:
        """Admit one request or raise :class:`QueueFull`; the slot is freed on exit
        (or, if a job of this ticket is still running, when that job returns)."""
        with self._lock:
            if self._admitted >= self.capacity:
                raise QueueFull(self._retry_after())
            self._admitted += 1
            self.max_admitted = max(self.max_admitted, self._admitted)
        self._changed()
        ticket = Ticket(self)
        try:
            yield ticket
        finally:
            ticket._close()

    def _release(self) -> None:
        with self._lock:
            self._admitted -= 1
        self._changed()

    def _retry_after(self) -> int:
        # Time for the jobs ahead to drain through the workers, at least one second.
        ahead = self._admitted - self.workers + 1
        estimate = self._mean_job_s * max(1, ahead) / self.workers
        return int(min(max(1, math.ceil(estimate)), max(1, math.ceil(self.timeout_s))))

    def _changed(self) -> None:
        if self._on_change is not None:
            self._on_change(self.running, self.waiting)

    def _job_started(self) -> None:
        with self._lock:
            self._running += 1
        self._changed()

    def _job_finished(self, seconds: float) -> None:
        with self._lock:
            self._running -= 1
            self._mean_job_s = 0.8 * self._mean_job_s + 0.2 * seconds
        self._changed()


class Ticket:
    """One admitted request; see :meth:`WorkerPool.reserve`."""

    def __init__(self, pool: WorkerPool) -> None:
        self._pool = pool
        self.admitted_at = time.perf_counter()
        self.queue_s = 0.0
        self._future: concurrent.futures.Future[Any] | None = None
        self._cancel = threading.Event()
        self._released = False
        self._release_lock = threading.Lock()

    def remaining_s(self) -> float:
        """Seconds left of this request's time limit."""
        return self._pool.timeout_s - (time.perf_counter() - self.admitted_at)

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """Run ``fn(*args)`` in a worker thread within the remaining time limit.

        Raises
        ------
        JobTimeout
            The time limit passed (the job is cancelled or told to stop).
        RuntimeError
            The pool is not started, or this ticket already ran a job.
        """
        executor = self._pool._executor
        if executor is None:
            raise RuntimeError("worker pool is not running")
        if self._future is not None:
            raise RuntimeError("a ticket runs one job")
        submitted = time.perf_counter()

        def job() -> T:
            self.queue_s = time.perf_counter() - submitted
            _local.cancel = self._cancel
            self._pool._job_started()
            start = time.perf_counter()
            try:
                raise_if_cancelled()
                return fn(*args)
            finally:
                self._pool._job_finished(time.perf_counter() - start)
                _local.cancel = None

        self._future = executor.submit(job)
        self._future.add_done_callback(lambda _: self._release_once())
        waiter = asyncio.wrap_future(self._future)
        remaining = self.remaining_s()
        done, _ = await asyncio.wait({waiter}, timeout=max(0.0, remaining))
        if not done:
            # Nobody will read the late result; retrieve it so asyncio does not warn.
            waiter.add_done_callback(lambda f: f.cancelled() or f.exception())
            self._cancel.set()
            self._future.cancel()  # succeeds only if the job has not started
            raise JobTimeout(self._pool.timeout_s)
        return waiter.result()

    def _close(self) -> None:
        # Without a job, or with one that finished or was cancelled, free the slot now;
        # a running job frees it from its done-callback.
        self._cancel.set()
        if self._future is None or self._future.done():
            self._release_once()

    def _release_once(self) -> None:
        with self._release_lock:
            if self._released:
                return
            self._released = True
        self._pool._release()


def _init_worker(torch_threads: int) -> None:
    import torch

    torch.set_num_threads(torch_threads)


def _noop(_: int) -> None:
    time.sleep(0.01)  # keep each thread busy briefly so the pool spawns all of them
