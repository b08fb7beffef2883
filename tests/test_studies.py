"""Studies on a cluster, resumable, with their faults (mml_sim.studies.runner
and .store).  The cluster is the real thing: ``dask scheduler`` and ``dask
worker`` processes on localhost, started as a user starts them; the tools
are run as a user runs them, in processes of their own."""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mml_sim.model import preset
from mml_sim.studies import sweep as sweep_mod
from mml_sim.studies.runner import Study
from mml_sim.studies.store import Store, key_of

BIN = Path(sys.executable).parent
# 20 cheap points (few periods, a loose tolerance): the cluster's work
FREQS20 = [8.0 + 1.5 * k for k in range(20)]
SWEEP_ARGS = ["--periods", "4", "--steady", "2", "--rtol", "1e-5", "--json"]


def _env():
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


@pytest.fixture
def cluster(tmp_path):
    """A Dask scheduler and two one-thread workers (no nanny: a killed worker
    stays dead), on 127.0.0.1 with free ports.  Yields (address, workers)."""
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--dashboard-address", "127.0.0.1:0",
                               "--scheduler-file", str(sched_file)], env=_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sched_file.exists(), "the scheduler did not start"
        time.sleep(0.2)
        addr = json.loads(sched_file.read_text())["address"]
        workers = [subprocess.Popen([str(BIN / "dask"), "worker", addr, "--nthreads", "1",
                                     "--host", "127.0.0.1", "--no-nanny", "--no-dashboard",
                                     "--name", f"w{k}"], env=_env(),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True) for k in range(2)]
        procs += workers
        from distributed import Client
        with Client(addr, timeout=30) as c:
            c.wait_for_workers(2, timeout=60)
            # both workers import the study code before the first task: a
            # worker still importing on a busy machine would otherwise leave
            # a short sweep to the other (the tests check both take part)
            c.run(lambda: [__import__(m) for m in ("mml_sim.studies.sweep",
                                                   "mml_sim.studies.optimize")] and None)
        yield addr, workers
    finally:
        # the workers first (they tell the scheduler they go), then the scheduler
        for group in (procs[1:], procs[:1]):
            for p in group:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in group:
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)


def _run(*args, timeout=300, **kw):
    return subprocess.run([str(BIN / args[0]), *args[1:]], capture_output=True, text=True,
                          timeout=timeout, env=_env(), **kw)


def _rows(stdout: str) -> list[dict]:
    """A sweep's results without its timing (what a study computes)."""
    rows = json.loads(stdout)["results"]
    for r in rows:
        r.pop("wall_s")
    return rows


def _count(store_dir: Path) -> tuple[int, int]:
    """(rows, highest arrival number): equal when nothing was stored twice."""
    with sqlite3.connect(store_dir / "study.sqlite") as db:
        n, top = db.execute("select count(*), max(seq) from evaluations").fetchone()
    return n, top or 0


def _wait_rows(store_dir: Path, n: int, proc, timeout=120) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (store_dir / "study.sqlite").exists():
            try:
                got = _count(store_dir)[0]
            except sqlite3.OperationalError:      # the table not made yet
                got = 0
            if got >= n:
                return got
        assert proc.poll() is None, f"the study ended early: {proc.communicate()}"
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} evaluations in the store after {timeout} s")


# ------------------------------------------------------------ the cluster
def test_a_sweep_and_an_optimisation_on_a_dask_cluster_equal_the_local_run(cluster, tmp_path):
    addr, _ = cluster
    freqs = [repr(f) for f in FREQS20]
    local = _run("mml-sweep", "--freqs", *freqs, *SWEEP_ARGS, "--jobs", "2")
    on = _run("mml-sweep", "--freqs", *freqs, *SWEEP_ARGS, "--cluster", addr,
              "--out", str(tmp_path / "s"))
    assert local.returncode == 0 and on.returncode == 0, (local.stderr, on.stderr)
    assert _rows(on.stdout) == _rows(local.stdout)          # bit for bit
    assert len(_rows(on.stdout)) == 20 and f"dask: the Dask cluster at {addr}" in on.stderr
    with Store(tmp_path / "s") as st:
        recs = st.records("sweep.point")
    assert len(recs) == 20 and len({r.worker for r in recs}) == 2   # both workers took part
    assert all(r.worker.startswith("tcp://127.0.0.1:") for r in recs)
    # a short optimisation, local and on the cluster: the same search and optimum
    common = ["--budget", "50", "--seed", "3", "--waveform-budget", "0"]
    a = _run("mml-optimize", *common, "--out", str(tmp_path / "oa"), "--jobs", "2", timeout=600)
    b = _run("mml-optimize", *common, "--out", str(tmp_path / "ob"), "--cluster", addr,
             timeout=600)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    ra = json.loads((tmp_path / "oa" / "result.json").read_text())
    rb = json.loads((tmp_path / "ob" / "result.json").read_text())
    assert ra["x"] == rb["x"] and ra["optimum"]["speed_m_s"] == rb["optimum"]["speed_m_s"]
    assert ra["search"]["history"] == rb["search"]["history"]
    no_time = lambda d: {k: {kk: vv for kk, vv in v.items() if kk != "wall_s"}  # noqa: E731
                         for k, v in d.items()}
    assert no_time(ra["paper"]) == no_time(rb["paper"])
    # resumed, the optimisation takes every evaluation from the store: the
    # same result, nothing stored again
    before = _count(tmp_path / "ob")
    c = _run("mml-optimize", *common, "--out", str(tmp_path / "ob"), "--cluster", addr,
             "--resume", timeout=600)
    assert c.returncode == 0, c.stderr
    rc = json.loads((tmp_path / "ob" / "result.json").read_text())
    assert rc["x"] == rb["x"] and rc["optimum"]["speed_m_s"] == rb["optimum"]["speed_m_s"]
    assert _count(tmp_path / "ob") == before
    # mml-study info reads the store: progress by kind and the best so far
    info = _run("mml-study", "info", str(tmp_path / "ob"), "--json")
    d = json.loads(info.stdout)
    s0 = ra["search"]["seeds"][0]
    assert d["by_kind"]["optimize.objective"] == {"ok": s0["nfev_global"]}
    assert d["planned"]["optimize.objective"] == s0["nfev_global"]
    assert d["by_kind"]["optimize.local"] == {"ok": 1}
    # the best stored: the global stage's penalised objective or the local
    # stage's answer (minus its value), whichever is lower
    assert d["best"]["value"] == -max(s0["value"], s0["value_global"])
    assert "best so far" in _run("mml-study", "info", str(tmp_path / "ob")).stdout


def test_a_worker_killed_mid_study_changes_nothing(cluster, tmp_path):
    addr, workers = cluster
    freqs = [repr(8.0 + 0.5 * k) for k in range(40)]
    ref = _run("mml-sweep", "--freqs", *freqs, *SWEEP_ARGS, "--jobs", "2")
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "s"
    p = subprocess.Popen([str(BIN / "mml-sweep"), "--freqs", *freqs, *SWEEP_ARGS,
                          "--cluster", addr, "--out", str(out)], env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_rows(out, 6, p)
        workers[0].kill()                        # SIGKILL: its tasks are lost with it
        stdout, stderr = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, stderr
    assert workers[0].wait(10) == -signal.SIGKILL
    assert _rows(stdout) == _rows(ref.stdout)
    assert _count(out) == (40, 40)
    with Store(out) as st:                       # the dead worker had done some of them
        assert len({r.worker for r in st.records()}) == 2


def test_a_client_killed_mid_study_resumes_to_the_same_result(tmp_path):
    freqs = [repr(8.0 + 0.5 * k) for k in range(40)]
    ref = _run("mml-sweep", "--freqs", *freqs, *SWEEP_ARGS, "--jobs", "2")
    out = tmp_path / "s"
    p = subprocess.Popen([str(BIN / "mml-sweep"), "--freqs", *freqs, *SWEEP_ARGS,
                          "--jobs", "2", "--out", str(out)], env=_env(),
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        _wait_rows(out, 10, p)
    finally:
        os.killpg(p.pid, signal.SIGKILL)         # the client and its pool, at once
        p.wait(10)
    n_before, _ = _count(out)
    assert 10 <= n_before < 40, "the study was not interrupted"
    r = _run("mml-sweep", "--freqs", *freqs, *SWEEP_ARGS, "--jobs", "2", "--out", str(out),
             "--resume")
    assert r.returncode == 0, r.stderr
    assert _rows(r.stdout) == _rows(ref.stdout)
    # every point once: none computed twice (a second one would raise seq)
    assert _count(out) == (40, 40)
    # a second resume runs nothing
    again = _run("mml-sweep", "--freqs", *freqs, *SWEEP_ARGS, "--out", str(out), "--resume")
    assert _rows(again.stdout) == _rows(ref.stdout) and _count(out) == (40, 40)
    # without --resume the folder starts a new study; the old store is kept once
    _run("mml-sweep", "--freqs", freqs[0], *SWEEP_ARGS, "--out", str(out))
    assert _count(out) == (1, 1) and (out / "study.sqlite.old").is_file()


# ------------------------------------------------------------ failures
def flaky(x: float) -> float:
    """A test evaluation: raises for negative inputs."""
    if x < 0:
        raise ValueError(f"no design at {x}")
    return math.sqrt(x)


def killer(x: float) -> float:
    """A test evaluation whose worker dies (out of memory, a crash)."""
    if x == 13.0:
        os._exit(3)
    return x


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failing_evaluation_is_recorded_with_its_reason(tmp_path, jobs):
    with Study(jobs=jobs, out=tmp_path, quiet=True) as st:
        recs = st.map("test.flaky", flaky, [{"x": v} for v in (4.0, -1.0, 9.0)])
        assert [r.status for r in recs] == ["ok", "failed", "ok"]
        assert recs[0].outputs == 2.0 and "ValueError: no design at -1.0" in recs[1].error
        # the optimiser's view: a failure is infeasible
        m = st.scipy_map("test.flaky", flaky, lambda v: {"x": float(v)}, 1e4)
        assert m(None, [4.0, -2.0]) == [2.0, 1e4]
    with Store(tmp_path) as s:
        failed = [r for r in s.records() if r.status == "failed"]
        assert {r.inputs["x"] for r in failed} == {-1.0, -2.0}
    # resumed: the deterministic failure is taken as it is, not run again
    with Study(jobs=jobs, out=tmp_path, resume=True, quiet=True) as st:
        recs = st.map("test.flaky", flaky, [{"x": v} for v in (4.0, -1.0, 9.0)])
        assert st.ran == 0 and [r.status for r in recs] == ["ok", "failed", "ok"]


def test_a_dead_pool_worker_is_replaced_and_a_killer_recorded_lost(tmp_path):
    with Study(jobs=2, out=tmp_path, quiet=True) as st:
        recs = st.map("test.killer", killer, [{"x": float(v)} for v in range(10, 17)])
    by = {r.inputs["x"]: r for r in recs}
    assert by[13.0].status == "lost" and "broke" in by[13.0].error
    assert all(by[float(v)].ok and by[float(v)].outputs == v for v in range(10, 17) if v != 13)
    # lost is the machine's doing, not the inputs': a resumed study runs it again
    with Study(jobs=1, out=tmp_path, resume=True, quiet=True) as st:
        assert st._stored(key_of("test.killer", {"x": 13.0})) is None
        assert st._stored(key_of("test.killer", {"x": 12.0})).outputs == 12.0


def test_an_evaluation_past_its_time_budget_is_recorded_as_timed_out(tmp_path):
    # 3 Hz over 4000 periods at rtol 1e-9 would take ~10 s here, over 4
    # periods at rtol 1e-5 ~5 ms: a 1 s budget parts them at any load (and
    # stops the slow one after 1 s)
    slow = ["--freqs", "3", "--periods", "4000", "--steady", "2", "--rtol", "1e-9"]
    r = _run("mml-sweep", *slow, "--time-budget", "1", "--json", "--jobs", "1",
             "--out", str(tmp_path))
    assert r.returncode == 1
    assert "3 Hz: timeout: past its time budget of 1 s" in r.stderr
    d = json.loads(r.stdout)
    assert [f["status"] for f in d["failed"]] == ["timeout"] and d["results"] == []
    with Store(tmp_path) as s:
        assert [r.status for r in s.records()] == ["timeout"]
    # the library: the fast point's result stands beside the slow one's failure
    spec = [[preset("table1").to_dict(), [0.0, 0.0]]]
    pts = [{"specs": spec, "f": 3.0, "bx": 0.01, "by": 0.01, "rtol": rt, "periods": per,
            "hydro": {"hydro": "rft"}} for rt, per in ((1e-9, [4000, 2]), (1e-5, [4, 2]))]
    with Study(jobs=2, budget_s=1.0, quiet=True) as st:
        recs = st.map("sweep.point", sweep_mod.point, pts)
    assert [r.status for r in recs] == ["timeout", "ok"]
    assert recs[1].outputs == sweep_mod.point(**pts[1])
    with pytest.raises(sweep_mod.StudyFailed) as e:
        with Study(jobs=1, budget_s=0.2, quiet=True) as s2:
            sweep_mod.sweep(preset("table1"), [3.0], rtol=1e-9, periods=(4000, 2), study=s2)
    assert e.value.failures[0]["status"] == "timeout" and e.value.rows == []


@pytest.mark.parametrize("args,words", [
    (["--cluster", "bogus"], "--cluster: expected tcp://HOST:PORT or local:N"),
    (["--cluster", "local:0"], "--cluster"),
    (["--resume"], "--resume needs the study's --out folder"),
    (["--jobs", "2", "--cluster", "local:2"], "one or the other"),
    (["--time-budget", "-1"], "--time-budget"),
])
def test_bad_study_options_exit_2(args, words):
    r = _run("mml-sweep", "--freqs", "8", *args)
    assert r.returncode == 2 and words in r.stderr


def test_mml_study_info_on_something_that_is_not_a_store(tmp_path):
    r = _run("mml-study", "info", str(tmp_path))
    assert r.returncode == 2 and "no study store here" in r.stderr
    (tmp_path / "study.sqlite").write_text("not a database")
    r = _run("mml-study", "info", str(tmp_path))
    assert r.returncode == 2 and "not a study store" in r.stderr


def _blas_threads() -> dict:
    """The most threads any loaded BLAS / OpenMP library would use now."""
    from threadpoolctl import threadpool_info
    import numpy as np
    np.linalg.solve(np.eye(3), np.ones(3))           # a BLAS loaded for sure
    return {"threads": max(i["num_threads"] for i in threadpool_info())}


def test_an_evaluation_runs_on_one_blas_thread_wherever_it_lands():
    """run_task limits BLAS / OpenMP to one thread for the evaluation (the
    backends already use every core; a threaded reduction would also round
    differently from one worker to another) and gives the threads back."""
    from threadpoolctl import threadpool_info
    from mml_sim.studies.runner import run_task
    before = max(i["num_threads"] for i in threadpool_info())
    r = run_task(_blas_threads, {}, None)
    assert r["status"] == "ok" and r["outputs"]["threads"] == 1
    assert max(i["num_threads"] for i in threadpool_info()) == before
