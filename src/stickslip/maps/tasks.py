"""Tasks of maps and sensitivity studies on the campaign's backends, results as they finish."""

from __future__ import annotations

import concurrent.futures

from stickslip.campaign.workers import ForkedWorkers, resolve_backend


def run_tasks(fn, arguments: list, *, backend: str = "auto", n_jobs: int = 1):
    """Yield ``fn(*args)`` for every tuple of ``arguments``, in the order they finish.

    One job, or ``"sequential"``: in this process. ``"multiprocessing"`` (what ``"auto"``
    stands for on Linux): the campaign's forked workers (:class:`ForkedWorkers`, ready in
    milliseconds). Other backends (``loky``, ``threading``, ``dask``): joblib's."""
    backend = resolve_backend(backend)
    if n_jobs == 1 or backend == "sequential" or not arguments:
        for args in arguments:
            yield fn(*args)
        return
    if backend == "multiprocessing":
        pool = ForkedWorkers(min(n_jobs, len(arguments)))
        try:
            futures = [pool.submit(fn, *args) for args in arguments]
            for future in concurrent.futures.as_completed(futures):
                yield future.result()
        finally:
            pool.shutdown(kill_workers=True)
        return
    import joblib

    with joblib.parallel_config(backend=backend, n_jobs=n_jobs):
        yield from joblib.Parallel(return_as="generator_unordered")(
            joblib.delayed(fn)(*args) for args in arguments)
