import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from stickslip.campaign.runner import Campaign
from stickslip.campaign.store import open_store
from stickslip.campaign.batches import realization_rng, stochastic_model
from stickslip.config.parse import parse_config
from stickslip.errors import StickslipError
from stickslip.solver import kernel

CONFIG = """
[simulation]
duration = 12.0
[uncertainty.a0]
distribution = "gamma"
mean = 4705.80
dispersion = 0.1
[uncertainty.g1]
distribution = "uniform"
lower = 1.5
upper = 2.5
[uncertainty.torque_factor]
dispersion = 0.05
correlation_length = 0.5
"""
DATA = ("bit_speed", "bit_torque", "bit_acceleration", "top_torque", "a0", "g1", "status",
        "period", "speed_max", "bit_speed_envelope")


def config(text=CONFIG):
    return parse_config(text, "test.toml")


def load(store):
    with open_store(store) as ds:
        return {name: ds[name].values for name in DATA}


def assert_same(a, b):
    for name in DATA:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    store = tmp_path_factory.mktemp("ref") / "ref.zarr"
    summary = Campaign(config(), store, samples=20, seed=42, batch_size=8, n_jobs=1,
                       backend="sequential", progress=False).run()
    assert summary["ok"] == 20
    return load(store)


def test_store_schema_and_parameters_follow_the_seed_sequence(reference, tmp_path):
    assert reference["bit_speed"].shape == (20, 601)
    # realization i's a0 is the first draw of SeedSequence(42).spawn(20)[i] from its Gamma law
    law = stochastic_model(config()).parameters["a0"]
    children = np.random.SeedSequence(42).spawn(20)
    for i in (0, 7, 19):
        expected = law.sample(1, np.random.default_rng(children[i]))[0]
        assert reference["a0"][i] == expected
        assert law.sample(1, realization_rng(42, i))[0] == expected


def test_batch_size_and_jobs_do_not_change_results(reference, tmp_path):
    store = tmp_path / "b.zarr"
    Campaign(config(), store, samples=20, seed=42, batch_size=5, n_jobs=2, backend="loky",
             progress=False).run()
    assert_same(load(store), reference)
    with open_store(store) as ds:
        assert ds.bit_speed.attrs["units"] == "rad s-1"
        assert ds.attrs["seed_entropy"] == "42" and "[uncertainty.a0]" in ds.attrs["config"]
        assert ds.a0.attrs["units"] == "N m"


def test_the_default_batches_are_the_kernel_s_calls_and_change_nothing(reference, tmp_path):
    # 64 a batch with the C kernel; the jobs' shares with the NumPy kernel (its cost a step is
    # mostly fixed): 10 + 10 on 2 jobs, with the bits of the reference's 8 + 8 + 4
    import json

    from stickslip.campaign.store import MANIFEST
    from stickslip.solver.kernel import rows_per_call

    assert rows_per_call(20, 2, "numpy", samples=601) == 10
    if "c" in kernel.available():
        assert rows_per_call(20, 2, "c") == 64
    store = tmp_path / "d.zarr"
    Campaign(config(), store, samples=20, seed=42, n_jobs=2, backend="loky", progress=False).run()
    assert json.loads((store / MANIFEST).read_text())["batch_size"] == rows_per_call(20, 2, samples=601)
    assert_same(load(store), reference)


def test_in_halves_isolates_the_failing_rows_in_few_calls():
    from stickslip.arrays import in_halves

    done, calls = np.zeros(64, int), []

    def run(rows):
        calls.append(rows.size)
        if np.isin(rows, [3, 40]).any():
            raise ValueError(f"rows {rows[0]}-{rows[-1]}")
        done[rows] += 1

    failed = in_halves(64, run, (ValueError,))
    assert [row for row, _ in failed] == [3, 40] and str(failed[0][1]) == "rows 3-3"
    assert np.array_equal(done, np.where(np.isin(np.arange(64), [3, 40]), 0, 1))  # the rest once
    assert len(calls) <= 1 + 2 * 2 * 6  # 2 k log2(n) for k = 2, n = 64 (one call a row: 64)

    def other(rows):
        raise KeyError("not one of the errors")

    with pytest.raises(KeyError):
        in_halves(4, other, (ValueError,))


def test_a_split_last_batch_and_one_job_give_the_same_store(reference, tmp_path):
    # one batch of 20 on 2 jobs: whoever takes it splits it (10 + 10, then the halves' halves
    # are below SMALLEST_SPLIT x 2), this process merges the parts and writes the chunk
    split = tmp_path / "split.zarr"
    Campaign(config(), split, samples=20, seed=42, batch_size=20, n_jobs=2, backend="loky",
             progress=False).run()
    assert_same(load(split), reference)
    single = tmp_path / "one.zarr"
    Campaign(config(), single, samples=20, seed=42, batch_size=8, n_jobs=1, backend="loky",
             progress=False).run()
    assert_same(load(single), reference)


def test_forked_workers_give_the_same_store(reference, tmp_path):
    store = tmp_path / "fork.zarr"
    Campaign(config(), store, samples=20, seed=42, batch_size=4, n_jobs=2,
             backend="multiprocessing", progress=False).run()
    assert_same(load(store), reference)


def test_auto_backend_forks_only_without_other_threads():
    import sys
    import threading

    from stickslip.campaign.workers import resolve_backend

    if not sys.platform.startswith("linux"):
        assert resolve_backend("auto") == "loky"
        return
    assert resolve_backend("auto") == ("multiprocessing" if threading.active_count() == 1
                                       else "loky")
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert resolve_backend("auto") == "loky"  # a fork would copy this thread's locks, not it
    finally:
        release.set()
        other.join()
    assert resolve_backend("dask") == "dask"


def _campaign_command(tmp_path, store, jobs: int, backend: str) -> list[str]:
    """`stickslip campaign` on CONFIG: 20 realizations in batches of 2, seed 42."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    return [sys.executable, "-m", "stickslip.cli", "campaign", str(cfg), "--samples", "20",
            "--jobs", str(jobs), "--seed", "42", "--out", str(store), "--batch-size", "2",
            "--backend", backend, "--no-progress"]


def _markers(store) -> int:
    """Done-markers written (a marker's temporary file, left by a kill mid-write, is not one)."""
    return sum(".tmp" not in p.name for p in store.glob("campaign/done-0*"))


def _wait_for_markers(store, count: int, timeout: float = 120.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and _markers(store) < count:
        time.sleep(0.01)


def _processes_with(text: str) -> list[int]:
    pids = []
    for cmdline in __import__("pathlib").Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if text in cmdline.read_bytes().decode(errors="replace"):
                pids.append(int(cmdline.parent.name))
        except OSError:
            pass
    return pids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked workers: Linux only")
def test_forked_workers_die_with_a_sigkilled_command_which_then_resumes(tmp_path, reference):
    store = tmp_path / "forked-kill.zarr"
    cmd = _campaign_command(tmp_path, store, jobs=2, backend="multiprocessing")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _wait_for_markers(store, 2)
    os.kill(proc.pid, signal.SIGKILL)  # the command only: its workers must follow
    proc.wait()
    from stickslip.solver.kernel import resolve

    # a worker follows when it has finished its batch: seconds on the NumPy kernel
    deadline = time.time() + (10 if resolve() == "c" else 120)
    while time.time() < deadline and _processes_with(str(store)):
        time.sleep(0.05)
    assert _processes_with(str(store)) == []
    code = subprocess.run(cmd, capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    assert_same(load(store), reference)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked workers: Linux only")
def test_a_forked_worker_that_dies_is_found_not_waited_for():
    from stickslip.campaign.workers import ForkedWorkers

    pool = ForkedWorkers(1)
    try:
        pool.submit(os._exit, 3)
        deadline = time.time() + 10
        with pytest.raises(RuntimeError, match="died with exit code 3"):
            while time.time() < deadline:
                pool.check()
                time.sleep(0.02)
    finally:
        pool.shutdown(kill_workers=True)


def test_merged_parts_are_the_batch_in_order():
    from stickslip.campaign.store import SERIES
    from stickslip.campaign.batches import merge_results

    def part(a, b):
        rows = np.arange(a, b, dtype=float)[:, None] * np.ones((1, 3))
        return {"start": a, "stop": b, "series": {n: rows for n in SERIES},
                "status": np.zeros(b - a, np.int8), "params": {"a0": rows[:, 0]},
                "indicators": {"period": rows[:, 0]}, "errors": [f"e{a}"], "worker_peak_mb": a}

    merged = merge_results([part(0, 3), part(3, 5)])
    assert (merged["start"], merged["stop"]) == (0, 5)
    np.testing.assert_array_equal(merged["series"]["bit_speed"][:, 0], np.arange(5))
    np.testing.assert_array_equal(merged["params"]["a0"], np.arange(5))
    assert merged["errors"] == ["e0", "e3"] and merged["worker_peak_mb"] == 3


@pytest.mark.slow
def test_dask_backend_gives_the_same_store(reference, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster):
        store = tmp_path / "d.zarr"
        Campaign(config(), store, samples=20, seed=42, batch_size=8, n_jobs=2, backend="dask",
                 progress=False).run()
    assert_same(load(store), reference)


def test_store_from_another_config_or_seed_is_refused(tmp_path):
    store = tmp_path / "s.zarr"
    Campaign(config(), store, samples=4, seed=1, batch_size=4, backend="sequential",
             progress=False).run()
    other = config(CONFIG.replace("dispersion = 0.1", "dispersion = 0.2"))
    with pytest.raises(StickslipError, match="store was made with another config"):
        Campaign(other, store, samples=4, seed=1, backend="sequential", progress=False).run()
    with pytest.raises(StickslipError, match="store was made with another seed"):
        Campaign(config(), store, samples=4, seed=2, backend="sequential", progress=False).run()
    # the same config with other comments and layout is the same campaign: resumes, nothing to do
    same = config("# a comment\n" + CONFIG)
    summary = Campaign(same, store, samples=4, seed=1, backend="sequential", progress=False).run()
    assert summary["computed"] == 0


def test_store_made_by_the_other_kernel_is_refused_not_mixed(tmp_path):
    import json

    from stickslip.campaign.store import MANIFEST
    from stickslip.solver.kernel import resolve

    store = tmp_path / "kern.zarr"
    Campaign(config(), store, samples=4, seed=1, batch_size=4, backend="sequential",
             progress=False).run()
    manifest = json.loads((store / MANIFEST).read_text())
    assert manifest["kernel"] == resolve()
    other = "numpy" if manifest["kernel"] == "c" else "c"
    manifest["kernel"] = other  # as if the other kernel had made it
    (store / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(StickslipError, match=rf"made with the {other} kernel, this run uses the "
                       rf"{resolve()} kernel; resume with STICKSLIP_KERNEL={other}"):
        Campaign(config(), store, samples=4, seed=1, backend="sequential", progress=False).run()


def test_a_diverging_realization_is_recorded_and_the_campaign_finishes(tmp_path):
    store = tmp_path / "div.zarr"
    summary = Campaign(config(), store, samples=12, seed=3, batch_size=4, backend="sequential",
                       progress=False, speed_limit=31.0).run()
    status = load(store)["status"]
    assert summary["diverged"] == int(np.sum(status == 1)) > 0
    assert summary["ok"] == int(np.sum(status == 0)) > 0
    speed = load(store)["bit_speed"]
    assert np.all(np.isnan(speed[status == 1, -1])) and np.all(np.isfinite(speed[status == 0]))


def test_sigkilled_campaign_resumes_to_the_identical_store(tmp_path, reference):
    store = tmp_path / "k.zarr"
    cmd = _campaign_command(tmp_path, store, jobs=1, backend="sequential")
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    _wait_for_markers(store, 3)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = _markers(store)
    assert 3 <= finished < 10, finished  # killed part-way
    code = subprocess.run(cmd, capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    assert f"{2 * finished} found done" in code.stdout
    assert_same(load(store), reference)
