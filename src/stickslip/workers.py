"""Local worker processes for campaigns (joblib's reusable loky executor), started early.

A loky worker needs about half a second to be ready (its interpreter, joblib, numpy and
stickslip), so the command line starts them before its own imports, in a thread; the
campaign then takes the started pool instead of waiting for a new one."""

from __future__ import annotations

import concurrent.futures
import threading

_EARLY: dict = {}
_STARTED: list = []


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
