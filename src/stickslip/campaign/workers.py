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


# what a batch needs, imported by each worker as it starts (the modules below the campaign:
# naming the campaign here would be an import cycle)
WARM_MODULES = ("stickslip.config.parse", "stickslip.solver.scheme", "stickslip.cycles.indicators",
                "stickslip.stochastic")


def _warm() -> None:
    import importlib

    for name in WARM_MODULES:
        importlib.import_module(name)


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


class WorkerDied(RuntimeError):
    """A local worker process ended while it held a task."""


def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)
    except Exception:  # noqa: BLE001 - best effort: the closed pipe ends the worker anyway
        pass


def _serve(conn, others) -> None:
    """A forked worker's loop: run ``(fn, args, kwargs)`` tasks from ``conn``, send back
    ``(ok, value)``; end at the pipe's end of file (the parent has gone)."""
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()
    for other in others:  # the parent's ends: the parent's death must close every pipe
        other.close()
    while True:
        try:
            fn, args, kwargs = conn.recv()
        except (EOFError, OSError):
            os._exit(0)
        try:
            reply = (True, fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - sent back to the caller
            reply = (False, exc)
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable exception
            try:
                conn.send((False, RuntimeError(f"{type(exc).__name__}: {exc}")))
            except (OSError, EOFError):
                os._exit(0)


class ForkedWorkers:
    """``n`` workers forked from this process, each with its own pipe (no lock shared with
    the workers, so a worker's death, however it happens, cannot leave this process waiting
    on a lock it held): they inherit this process's imports and caches, so they are ready in
    milliseconds, where a fresh loky worker needs half a second. ``submit`` returns a
    ``concurrent.futures.Future``; a thread of this process collects the replies and notices a
    dead worker at once (its task's future then fails with :class:`WorkerDied`, and so does
    every later one). Fork only before this process starts threads of its own. A worker dies
    with this process, SIGKILL included (PR_SET_PDEATHSIG, and the end of file on its pipe),
    and ignores SIGINT: Ctrl-C is handled here, which stops the workers."""

    def __init__(self, n: int):
        import multiprocessing

        ctx = multiprocessing.get_context("fork")
        self._lock = threading.Lock()
        self._conns, self._processes = [], []
        for _ in range(n):
            mine, theirs = ctx.Pipe(duplex=True)
            process = ctx.Process(target=_serve, args=(theirs, self._conns + [mine]), daemon=True)
            process.start()
            theirs.close()
            self._conns.append(mine)
            self._processes.append(process)
        self._busy: dict = {}  # worker index -> its task's future
        self._queue: list = []  # (future, fn, args, kwargs) waiting for an idle worker
        self._broken: BaseException | None = None
        self._closed = False
        self._collector = threading.Thread(target=self._collect, name="stickslip-collector",
                                           daemon=True)
        self._collector.start()

    def check(self) -> None:
        """Raise :class:`WorkerDied` if a worker has died."""
        for process in self._processes:
            if process.exitcode is not None and not self._closed:
                raise self._death(process)

    @staticmethod
    def _death(process) -> WorkerDied:
        code = process.exitcode
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        return WorkerDied(f"a local worker (pid {process.pid}) died with {how}; rerun the "
                          "command to resume")

    def submit(self, fn, *args, **kwargs) -> concurrent.futures.Future:
        future: concurrent.futures.Future = concurrent.futures.Future()
        with self._lock:
            self._note_deaths()  # a worker that died idle breaks the pool too
            broken = self._broken or (RuntimeError("the local workers are shut down")
                                      if self._closed else None)
            if broken is None:
                self._queue.append((future, fn, args, kwargs))
                self._dispatch()
        if broken is not None:
            future.set_exception(broken)
        return future

    def _note_deaths(self) -> None:
        """Mark the pool broken if any worker has died (with the lock held)."""
        if self._broken is None and not self._closed:
            for process in self._processes:
                if process.exitcode is not None:
                    self._broken = self._death(process)
                    break

    def _dispatch(self) -> None:
        """Hand queued tasks to idle workers (with the lock held)."""
        for i, conn in enumerate(self._conns):
            if not self._queue:
                return
            if i in self._busy or self._processes[i].exitcode is not None:
                continue
            future, fn, args, kwargs = self._queue.pop(0)
            try:
                conn.send((fn, args, kwargs))
            except (OSError, EOFError):  # it died: the collector fails the future
                pass
            self._busy[i] = future

    def _collect(self) -> None:
        from multiprocessing.connection import wait

        while not self._closed:
            with self._lock:
                busy = dict(self._busy)
            watched = {}
            for i in busy:
                watched[self._conns[i]] = i
                watched[self._processes[i].sentinel] = i
            if not watched:
                with self._lock:  # queued tasks and no busy worker: is any worker dead?
                    self._note_deaths()
                    stranded = [f for f, *_ in self._queue] if self._broken is not None else []
                    if stranded:
                        self._queue.clear()
                for future in stranded:
                    future.set_exception(self._broken)
                threading.Event().wait(0.02)
                continue
            try:
                ready = wait(list(watched), timeout=0.2)
            except OSError:  # closed under us by shutdown
                return
            done = self._replies(ready, watched)
            if done is None:
                return
            failed = []
            with self._lock:
                for i, reply, death in done:
                    future = self._busy.pop(i, None)
                    if future is None:
                        continue
                    if death is not None:
                        self._broken = self._broken or death
                        failed.append((future, death))
                    else:
                        failed.append((future, reply))
                if self._broken is not None:
                    failed += [(f, self._broken) for f, *_ in self._queue]
                    self._queue.clear()
                else:
                    self._dispatch()
            for future, outcome in failed:  # callbacks run outside the lock
                if isinstance(outcome, BaseException):
                    future.set_exception(outcome)
                elif outcome[0]:
                    future.set_result(outcome[1])
                else:
                    future.set_exception(outcome[1])

    def _replies(self, ready, watched) -> list | None:
        """(worker, reply, death) of the ready pipes and sentinels; None once shut down."""
        done = []
        for obj in ready:
            i = watched[obj]
            if any(d[0] == i for d in done):
                continue
            try:
                if self._conns[i].poll():
                    done.append((i, self._conns[i].recv(), None))
                    continue
            except (OSError, EOFError, TypeError, ValueError):
                # end of file (the worker has gone), or the pipe closed by shutdown between
                # poll and recv (its handle is None then: TypeError)
                if self._closed:
                    return None
            self._processes[i].join(timeout=1.0)
            done.append((i, None, self._death(self._processes[i])))
        return done

    def shutdown(self, wait: bool = True, kill_workers: bool = False) -> None:
        """Stop the workers: SIGKILL with ``kill_workers`` (idle ones, or on an error or a
        signal), else close their pipes (they end at the end of file). Never blocks on a lock
        a worker held."""
        import os
        import signal

        with self._lock:
            self._closed = True
            pending = list(self._busy.values()) + [f for f, *_ in self._queue]
            self._busy.clear()
            self._queue.clear()
        for process in self._processes:
            if kill_workers and process.exitcode is None:
                try:
                    os.kill(process.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for conn in self._conns:
            conn.close()
        if wait:
            for process in self._processes:
                process.join(timeout=5.0)
        self._collector.join(timeout=1.0)
        for future in pending:
            if not future.done():
                future.set_exception(RuntimeError("the local workers were stopped"))


def forked_workers(n: int) -> concurrent.futures.Future:
    """Future (already done) of :class:`ForkedWorkers` with ``n`` workers."""
    future: concurrent.futures.Future = concurrent.futures.Future()
    future.set_result(ForkedWorkers(n))
    return future
