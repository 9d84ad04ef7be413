"""Local worker processes for campaigns.

Two kinds: workers forked from the campaign's process (a multiprocessing pool with the fork
start method), ready in milliseconds with its imports and caches; and joblib's reusable loky
executor, fresh interpreters that need about half a second each (interpreter, joblib, numpy,
stickslip), which the command line therefore starts before its own imports, in a thread."""

from __future__ import annotations

import concurrent.futures
import sys
import threading

BACKENDS = ("auto", "multiprocessing", "loky", "dask", "threading", "sequential")
_EARLY: dict = {}
_STARTED: list = []


def resolve_backend(name: str) -> str:
    """The backend "auto" stands for here: joblib's multiprocessing pool (forked workers) on
    Linux while no other Python thread runs (a fork copies only the calling thread), else
    loky. Other names stand for themselves."""
    if name != "auto":
        return name
    import multiprocessing

    forkable = (sys.platform.startswith("linux")
                and "fork" in multiprocessing.get_all_start_methods())
    return "multiprocessing" if forkable and threading.active_count() == 1 else "loky"


def _warm() -> None:
    import stickslip.campaign  # noqa: F401  (what a batch needs)


def _start(n: int) -> concurrent.futures.Future:
    future: concurrent.futures.Future = concurrent.futures.Future()

    def target():
        try:
            from joblib.executor import get_memmapping_executor

            executor = get_memmapping_executor(n)
            for _ in range(n):
                executor.submit(_warm)
            future.set_result(executor)
        except BaseException as exc:  # raised where the pool is awaited
            future.set_exception(exc)

    threading.Thread(target=target, name="stickslip-workers", daemon=True).start()
    _STARTED.append(future)
    return future


def start_local_workers(n: int) -> None:
    """Start ``n`` workers now, for the next :func:`local_workers` call of this process."""
    if n >= 1 and n not in _EARLY:
        _EARLY[n] = _start(n)


def local_workers(n: int) -> concurrent.futures.Future:
    """Future of joblib's loky executor with ``n`` workers (the early one if started)."""
    return _EARLY.pop(n, None) or _start(n)


def stop_local_workers() -> None:
    """Stop the workers started here at once, for the end of a command: they are idle, and a
    polite shutdown (each worker's own interpreter exit) costs 0.1-0.2 s."""
    for future in _STARTED:
        try:
            future.result().shutdown(wait=True, kill_workers=True)
        except Exception:  # noqa: BLE001 - a pool that never started has nothing to stop
            pass
    _STARTED.clear()
    _EARLY.clear()


class ForkedWorkers:
    """``n`` workers forked from this process (a multiprocessing pool, ``fork`` start, the
    pool of joblib's "multiprocessing" backend without its memory-mapping of large arguments,
    which batches do not have, and without importing joblib: 0.1 s): they inherit this
    process's imports and caches, so they are ready in milliseconds, where a fresh loky worker
    needs half a second. ``submit`` returns a ``concurrent.futures.Future``. Fork only before
    this process starts threads of its own (zarr's state resets itself in the child).
    A worker dies with this process, SIGKILL included (it closes its copy of the task pipe's
    writing end, so it reads the end of file); a worker that dies alone is found by
    :meth:`check`, since the pool would replace it silently and its batch never come back."""

    def __init__(self, n: int):
        import multiprocessing

        self._pool = multiprocessing.get_context("fork").Pool(n)
        self._processes = list(self._pool._pool)  # the pool's own list (stable since 2.6)

    def check(self) -> None:
        """Raise if a worker has died."""
        for process in self._processes:
            if process.exitcode is not None:
                raise RuntimeError(f"a local worker (pid {process.pid}) died with exit code "
                                   f"{process.exitcode}; rerun the command to resume")

    def submit(self, fn, *args, **kwargs) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._pool.apply_async(fn, args, kwargs, callback=future.set_result,
                               error_callback=future.set_exception)
        return future

    def shutdown(self, wait: bool = True, kill_workers: bool = False) -> None:
        if kill_workers:
            self._pool.terminate()
        else:
            self._pool.close()
        if wait:
            self._pool.join()


def forked_workers(n: int) -> concurrent.futures.Future:
    """Future (already done) of :class:`ForkedWorkers` with ``n`` workers."""
    future: concurrent.futures.Future = concurrent.futures.Future()
    future.set_result(ForkedWorkers(n))
    return future
