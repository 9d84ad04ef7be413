"""Batches shared between local workers and the command itself (the ``multiprocessing`` and
``loky`` backends of :class:`stickslip.campaign.runner.Campaign`)."""

from __future__ import annotations

import collections
import queue
import threading

SMALLEST_SPLIT = 8  # realizations: a split batch's parts keep the C kernel's 8 lanes full


class SharedBatches:
    """Results of the pending batches on ``n_jobs`` cores: ``n_jobs - 1`` local workers (from
    the future ``pool``; none for one job) and this process. The workers take batches from the
    front, each fed the next as it finishes; this process takes them from the back. Whoever
    takes the last batch left splits it in two and leaves the other half (down to
    ``smallest_split`` realizations, :func:`stickslip.solver.kernel.smallest_split`), so the
    cores finish together. A half, or a batch run
    before the store (the future ``root``) is open, comes back whole and is written by the
    caller. Who computes a realization, and with which others, does not change its bits.

    ``run(start, stop, store)`` runs a batch here; ``submit(executor, start, stop, store)`` on a
    worker (a future); ``merge(parts)`` joins the halves of a split batch; ``store`` is the
    path a whole batch writes to."""

    def __init__(self, pending, *, pool, root, n_jobs: int, run, submit, merge, store: str,
                 smallest_split: int = SMALLEST_SPLIT):
        self.smallest_split = smallest_split
        self.todo = collections.deque((a, b, a, b) for a, b in pending)  # part, then its batch
        self.lock = threading.Lock()
        self.finished: queue.Queue = queue.Queue()
        self.outstanding = len(self.todo)  # tasks not yet back (a split makes one more)
        self.halves: dict = {}
        self.pool, self.root, self.n_jobs = pool, root, n_jobs
        self.run, self.submit, self.merge, self.store = run, submit, merge, store

    def _store_of(self, task):
        whole = task[:2] == task[2:]
        return self.store if whole and self.root.done() and self.root.exception() is None else None

    def _take(self, front: bool):
        with self.lock:
            if not self.todo:
                return None
            a, b, a0, b0 = self.todo.popleft() if front else self.todo.pop()
            if self.todo or self.pool is None or b - a < 2 * self.smallest_split:
                return a, b, a0, b0
            m = (a + b) // 2
            first, second = (a, m, a0, b0), (m, b, a0, b0)
            self.todo.append(second if front else first)
            self.outstanding += 1
            return first if front else second

    def _back(self, task, result):
        """The batch's result once all its parts are back (else None)."""
        with self.lock:
            self.outstanding -= 1
        if task[:2] == task[2:]:
            return result
        parts = self.halves.setdefault(task[2], [])
        parts.append(result)
        if sum(r["stop"] - r["start"] for r in parts) < task[3] - task[2]:
            return None
        return self.merge(sorted(self.halves.pop(task[2]), key=lambda r: r["start"]))

    def _feed(self, _=None):
        task = self._take(front=True)
        if task is not None:
            future = self.submit(self.pool.result(), task[0], task[1], self._store_of(task))
            # the next task only after a success: a failed pool fails every later task
            future.add_done_callback(lambda f: (self.finished.put((task, f)),
                                                f.exception() is None and self._feed()))

    def _start_workers(self, started):
        if started.exception() is None:  # else it is raised where the pool is awaited
            for _ in range(self.n_jobs - 1):
                self._feed()

    def _done(self) -> bool:
        with self.lock:
            return not self.outstanding

    def results(self):
        """The batches' results, in the order they finish."""
        if self.pool is not None:
            self.pool.add_done_callback(self._start_workers)
        while not self._done():
            while not self.finished.empty():
                task, future = self.finished.get()
                if (result := self._back(task, future.result())) is not None:
                    yield result
            task = self._take(front=False)
            if task is not None:
                result = self.run(task[0], task[1], self._store_of(task))
            else:
                if self._done():  # the last one came back above
                    break
                try:
                    task, future = self.finished.get(timeout=1.0)
                except queue.Empty:
                    pool = self.pool
                    if pool is not None and pool.done() and hasattr(pool.result(), "check"):
                        pool.result().check()  # a dead worker's batch would never come back
                    continue
                result = future.result()
            if (result := self._back(task, result)) is not None:
                yield result
