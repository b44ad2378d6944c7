"""The verification search of one frame's objects on several cores.

The search (:func:`fitting.verify.verify_pose`) is most of the estimate stage's time with the
network (about 0.3 s per object on these CPUs against 0.03 s for the network) and holds the GIL
(threads gave 1.09x on 2 cores), so :class:`VerifyPool` runs one object per worker process. The
search is a pure function of its inputs: the results are identical to running it in the stage's
own process (test ``test_verify_workers_give_the_output_of_the_estimate_process``).

Workers start as frames need them, from the first frame with two objects to search (from a
``forkserver`` where the OS has one, which has imported the search once; ``spawn`` elsewhere),
and take the largest masks first. A worker that dies is not replaced: that frame's search and
every later one run in the stage's own process, with a warning.
"""
from __future__ import annotations

import contextlib
import logging
import os
import multiprocessing as mp
from typing import Optional

__all__ = ["VerifyPool", "verify_workers", "usable_cores", "thread_limits", "THREAD_KEYS"]


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it)."""
    import os
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)

log = logging.getLogger(__name__)


def verify_workers(configured: int, replicas: int = 1) -> int:
    """Worker processes for the search: ``configured`` when set (1: none, in the stage), else
    (0) twice the stage's share of the cores (usable cores / estimate replicas), none when the
    share is one core. More workers than cores let the OS even out a frame's objects, whose
    searches differ in length: 3 objects on 2 cores took 1.70-1.95x less time with 3 workers,
    1.31-1.69x with 2. Workers start as frames need them (at most one per object)."""
    if configured:
        return int(configured)
    share = usable_cores() // max(1, int(replicas))
    return 2 * share if share >= 2 else 1


THREAD_KEYS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def thread_limits(n: int):
    """While processes are started (they read it as their libraries load): ``n`` OpenMP / BLAS
    threads each (``THREAD_KEYS`` in the environment); the environment as it was afterwards."""
    before = {k: os.environ.get(k) for k in THREAD_KEYS}
    os.environ.update({k: str(int(n)) for k in THREAD_KEYS})
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _one_thread_each():
    """While worker processes start: one BLAS / OpenMP thread each. The workers are the
    parallelism; a BLAS pool per worker (numpy's OpenBLAS sizes its own to the cores) spins on the
    cores the other workers and stages need (a frame's searches 3x slower on 2 cores)."""
    return thread_limits(1)


def _exit_with(pid: int, every_s: float = 1.0) -> None:
    """Worker initialiser: end this worker when process ``pid`` (the one that started the pool)
    is gone. A worker waits on a queue whose write end the other workers hold too, so it would
    outlive an estimate process that was killed (SIGKILL: no shutdown) for good."""
    import os
    import threading
    import time

    def watch():
        while True:
            time.sleep(every_s)
            try:
                os.kill(pid, 0)
            except (ProcessLookupError, PermissionError):    # gone (or its pid taken by another user's process)
                os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _search(job: tuple):
    """One object's search in a worker: (args, kwargs) of verify_pose."""
    from .verify import verify_pose
    args, kwargs = job
    return verify_pose(*args, **kwargs)


class VerifyPool:
    """``n`` worker processes for the objects' searches of a frame (n <= 1: none). ``offload``:
    every search goes to the workers, also one object's with one worker: the live search behind
    the stream then leaves the GIL to the stage's per-frame refinement (which holds it in
    kiss-icp) instead of taking turns with it."""

    def __init__(self, n: int, offload: bool = False):
        self.n = max(1, int(n)) if offload else int(n)
        self.offload = bool(offload)
        self._ex = None
        self._spawned = False       # workers started by spawn (no forkserver): each at a submit
        self.broken: Optional[str] = None

    @property
    def parallel(self) -> bool:
        return (self.n > 1 or self.offload) and self.broken is None

    def _executor(self):
        if self._ex is None:
            from concurrent.futures import ProcessPoolExecutor
            method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
            ctx = mp.get_context(method)
            if method == "forkserver":
                ctx.set_forkserver_preload(["fitting.verify"])
            self._ex = ProcessPoolExecutor(self.n, mp_context=ctx, initializer=_exit_with, initargs=(os.getpid(),))
            self._spawned = method != "forkserver"
            if not self._spawned:
                with _one_thread_each():        # the workers fork from it with its libraries loaded
                    from multiprocessing import forkserver
                    forkserver.ensure_running()
        return self._ex

    def search(self, jobs: list[tuple], sizes: Optional[list[int]] = None) -> list:
        """verify_pose(*args, **kwargs) for each (args, kwargs) of ``jobs``, in their order;
        ``sizes``: the work of each (e.g. mask pixels), the largest sent first."""
        from .verify import verify_pose
        if not self.parallel or (len(jobs) < 2 and not self.offload) or not jobs:
            return [verify_pose(*a, **k) for a, k in jobs]
        from concurrent.futures.process import BrokenProcessPool
        order = sorted(range(len(jobs)), key=lambda i: -(sizes[i] if sizes else 0))
        try:
            ex = self._executor()
            # spawn: each worker loads its libraries as it starts, at a submit
            with _one_thread_each() if self._spawned else contextlib.nullcontext():
                futures = {i: ex.submit(_search, jobs[i]) for i in order}
            return [futures[i].result() for i in range(len(jobs))]
        except (BrokenProcessPool, OSError) as e:       # a worker died or could not start; errors of
            self.broken = f"{type(e).__name__}: {e}"     # the search itself are raised as without workers
            log.warning("estimate: the verification's %d worker processes failed (%s); the search runs in "
                        "the estimate process from now on", self.n, self.broken)
            self.close()
            return [verify_pose(*a, **k) for a, k in jobs]

    def close(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None
