"""Studies on a cluster: the cost of the runner per task, and the speed-up
from one to two Dask workers (issue 26's targets: <= 5 ms per task on the
cluster path, >= 1.8x from 1 to 2 workers on 40 evaluations).

    python benchmarks/bench_studies.py [--address tcp://HOST:8786]

Without --address it starts distributed.LocalCluster's of one-thread worker
processes on 127.0.0.1 (a cluster of this machine's cores); with one, the
overhead is measured on that scheduler's workers.  Every evaluation goes
through mml_sim.studies.runner.Study with its SQLite store, as a study's do.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

from mml_sim.model import preset
from mml_sim.studies.runner import Study
from mml_sim.studies.sweep import point


def nothing(i: int) -> int:
    """An evaluation that costs nothing: what remains is the runner."""
    return i


def overhead(cluster: str | None, jobs: int | None, n: int = 400, repeats: int = 3) -> float:
    """Wall time per trivial task (ms), best of ``repeats``, store included."""
    out = []
    with tempfile.TemporaryDirectory() as d, Study(jobs=jobs, cluster=cluster, out=d,
                                                   quiet=True) as st:
        st.map("bench.warm", nothing, [{"i": -k - 1} for k in range(20)])
        for r in range(repeats):
            t0 = time.perf_counter()
            recs = st.map("bench.nothing", nothing, [{"i": r * n + k} for k in range(n)])
            out.append((time.perf_counter() - t0) / n * 1e3)
            assert all(x.ok for x in recs)
    return min(out)


def study_40(cluster: str) -> tuple[float, float]:
    """40 sweep points (Table 1, 8-27.5 Hz, rtol 1e-7): (wall s, worker s)."""
    spec = [[preset("table1").to_dict(), [0.0, 0.0]]]
    pts = [{"specs": spec, "f": 8.0 + 0.5 * k, "bx": 0.01, "by": 0.01, "rtol": 1e-7,
            "periods": [12, 4], "hydro": {"hydro": "rft"}} for k in range(40)]
    with Study(cluster=cluster, quiet=True) as st:
        st.map("bench.warm", nothing, [{"i": k} for k in range(8)])
        t0 = time.perf_counter()
        recs = st.map("sweep.point", point, pts)
        wall = time.perf_counter() - t0
    assert all(r.ok for r in recs)
    return wall, sum(r.wall_s for r in recs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--address", default=None, help="a running Dask scheduler")
    a = ap.parse_args(argv)
    print("per-task cost of the runner (a trivial evaluation, the store written), ms:")
    print(f"  in this process             {overhead(None, 1):7.3f}")
    print(f"  local pool of 2 processes   {overhead(None, 2):7.3f}")
    print(f"  Dask, {'the scheduler at ' + a.address if a.address else 'LocalCluster of 2':<22}"
          f"{overhead(a.address or 'local:2', None):7.3f}   (target <= 5)")
    if a.address:
        return 0
    print("a study of 40 evaluations (sweep points, Table 1, 12 periods at rtol 1e-7):")
    runs = {}
    for n in (1, 2):
        walls = [study_40(f"local:{n}") for _ in range(2)]
        runs[n] = min(w for w, _ in walls)
        work = statistics.mean(s for _, s in walls)
        print(f"  {n} worker{'s' if n > 1 else ' '}  {runs[n]:6.2f} s wall, {work:6.2f} s on "
              f"workers")
    print(f"  speed-up 1 -> 2 workers: x{runs[1] / runs[2]:.2f}   (target >= 1.8)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
