"""``mml-sweep`` (``ros2 run mml_sim sweep``): displacement per cycle and speed
against frequency for a preset or a parameter file (eq. 11 drive).

    mml-sweep --preset table1 --freqs 3 5 8 12 20 50 [--json] [--jobs 2]
    mml-sweep --freqs 4 8 16 --cluster tcp://127.0.0.1:8786 --out study/ [--resume]
    mml-sweep --params my_swimmer.json --bx 0.01 --by 0.01
    mml-sweep --hydro wall --wall-height 10e-6        # near a coverslip
    mml-sweep --hydro wall --side-wall=-45e-6          # along a channel side
    mml-sweep --hydro stokeslet --freqs 8              # hydrodynamic interactions
    mml-sweep --swimmers table1 multilayer@0,60 --hydro stokeslet --freqs 8

``--hydro`` picks the hydrodynamics (:mod:`mml_sim.model.medium`).
``--swimmers`` puts several swimmers (presets or JSON files, each optionally
``@x,y``: its head's start in um; default 200 um apart along y) under the
same field: independent under RFT and near walls, coupled through the fluid
with ``--hydro stokeslet``.

Runs in parallel over cores (one process per frequency), or on a Dask
cluster (``--cluster``); with ``--out DIR`` every point is kept in
DIR/study.sqlite as it finishes and ``--resume`` goes on from there
(:mod:`mml_sim.studies.runner`).  Shows progress on stderr, prints a table
(um, um/s) or JSON (SI); a point that fails is named with its reason (exit 1).  Steady values use the last
periods after the start-up transient (docs/science.md; see default_periods).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from mml_msgs_py.files import check_range

from ..fields import Oscillating
from ..model import SwimmerParams, load_params, preset
from ..model.analysis import cycle_stats
from ..model.many import cycle_stats_many
from ..model.params import design_spec
from ..model.medium import HYDRO, add_stokeslet_args, build, stokeslet_options
from .runner import Study, add_study_args, given_or_new, check_study_args as check_runner_args, \
    study_from_args

DEFAULT_FREQS = [3, 4, 5, 6, 8, 10, 12, 16, 20, 25, 30, 40, 50, 60, 70]


def point(specs, f, bx, by, rtol, periods, hydro) -> list[dict]:
    """One frequency of a sweep (a pure function of its inputs, run where
    the study puts it): one CycleStats dict per swimmer."""
    n, k = periods if periods else (None, None)
    wave = Oscillating(bx, by, f)
    models = [build(SwimmerParams.from_dict(d), **hydro) for d, _ in specs]
    if len(models) == 1:
        stats = [cycle_stats(models[0], wave, n, k, rtol=rtol, atol=rtol * 1e-2)]
    else:
        starts = [models[i].straight_state(*xy) for i, (_, xy) in enumerate(specs)]
        stats = cycle_stats_many(models, wave, n, k, starts,
                                 coupled=hydro.get("hydro") == "stokeslet", rtol=rtol,
                                 atol=rtol * 1e-2)
    out = []
    labels = [d.get("name", "") for d, _ in specs]
    if len(set(labels)) < len(labels):
        labels = [f"{n}#{k}" for k, n in enumerate(labels)]
    for (d, xy), cs, label in zip(specs, stats, labels):
        r = cs.as_dict()
        r["swimmer"] = label
        r["start_m"] = list(xy)
        out.append(r)
    return out


def point_inputs(specs, f, bx=0.01, by=0.01, rtol=1e-7, periods=None, hydro=None) -> dict:
    """The inputs of one :func:`point` (``specs``: [(params dict, (x0, y0))])."""
    return {"specs": [[d, [float(v) for v in xy]] for d, xy in specs], "f": float(f),
            "bx": float(bx), "by": float(by), "rtol": float(rtol),
            "periods": list(periods) if periods else None, "hydro": dict(hydro or {})}


class StudyFailed(RuntimeError):
    """Some evaluations of a study failed: ``failures`` (inputs, status,
    reason) and the ``rows`` of the others."""

    def __init__(self, failures: list[dict], rows: list):
        self.failures, self.rows = failures, rows
        super().__init__("; ".join(f"{f['what']}: {f['status']} ({f['error']})"
                                   for f in failures))


def sweep(params: SwimmerParams, freqs, bx: float = 0.01, by: float = 0.01, jobs: int | None = None,
          rtol: float = 1e-7, progress=None, periods: tuple[int, int] | None = None,
          hydro: dict | None = None, swimmers=None, study: Study | None = None) -> list[dict]:
    """CycleStats dicts for each frequency, in frequency order; ``periods``
    (total, steady) overrides :func:`default_periods`.  ``hydro``: keyword
    arguments of :func:`mml_sim.model.medium.build` (default RFT).
    ``swimmers``: several swimmers under the same field, a list of
    (SwimmerParams, (x0, y0)) instead of ``params``: then one dict per
    swimmer and frequency, frequency-major, with its ``swimmer`` name.
    ``study``: where the points run and are kept (:class:`.runner.Study`;
    default a local pool of ``jobs`` processes); a point that fails raises
    StudyFailed once all have run."""
    freqs = [float(f) for f in freqs]
    if not freqs or any(not (f > 0) for f in freqs):
        raise ValueError(f"freqs: need positive frequencies, got {freqs!r}")
    if periods is not None and not (1 <= periods[1] < periods[0]):
        raise ValueError(f"periods: need 1 <= steady < total, got {periods!r}")
    hydro = dict(hydro or {})
    if swimmers is None:
        specs = [(params.to_dict(), (0.0, 0.0))]
    else:
        specs = [(p.to_dict(), tuple(float(v) for v in xy)) for p, xy in swimmers]
        if not specs:
            raise ValueError("swimmers: need at least one")
    for d, _ in specs:                      # refuse a bad setting before any work
        build(SwimmerParams.from_dict(d), **hydro)
    work = [point_inputs(specs, f, bx, by, rtol, periods, hydro) for f in freqs]
    done = [0]

    def arrived(i, rec):
        done[0] += 1
        if progress and rec.ok:
            progress(done[0], len(work), dict(rec.outputs[0], wall_s=rec.wall_s))
    with given_or_new(study, jobs=min(jobs or os.cpu_count() or 1, len(work))) as st:
        recs = st.map("sweep.point", point, work, desc="sweep", on_result=arrived)
    rows, failures = [], []
    for w, rec in zip(work, recs):
        if rec.ok:
            rows.append([dict(r, wall_s=rec.wall_s) for r in rec.outputs])
        else:
            failures.append({"what": f"{w['f']:g} Hz", "status": rec.status,
                             "error": rec.error})
    rows.sort(key=lambda rs: rs[0]["frequency_hz"])
    flat = [rs[0] for rs in rows] if swimmers is None else [r for rs in rows for r in rs]
    if failures:
        raise StudyFailed(failures, flat)
    return flat


def parse_swimmer(spec: str):
    """'table1', 'my.json' or either with '@x,y[,theta]' (um, rad):
    (SwimmerParams, start in SI or None), as :func:`params.design_spec`."""
    try:
        return design_spec(spec)
    except ValueError as exc:
        raise ValueError(f"--swimmers: expected NAME[@x,y] with x, y in um, got {spec!r} "
                         f"({exc})") from None


def table(rows: list[dict]) -> str:
    many = len({r.get("swimmer", "") for r in rows}) > 1 or \
        len(rows) > len({r["frequency_hz"] for r in rows})
    lines = [(f"{'swimmer':>14} " if many else "") +
             f"{'f (Hz)':>8} {'steady disp/cycle (um)':>24} {'speed (um/s)':>13} "
             f"{'first cycle (um)':>17} {'periods':>9}"]
    for r in rows:
        a, b = r["steady_periods"]
        lines.append((f"{r.get('swimmer', ''):>14} " if many else "") +
                     f"{r['frequency_hz']:8.2f} {r['steady_m'] * 1e6:24.4f} "
                     f"{r['speed_m_s'] * 1e6:13.3f} {r['first_cycle_m'] * 1e6:17.4f} "
                     f"{a:>4}-{b:<4}")
    return "\n".join(lines)


# what a study of this model can ask for (the rig's field generator's ranges)
MAX_FREQUENCY_HZ = 1000.0
MAX_FIELD_T = 1.0


def check_study_args(a) -> None:
    """The command line's numbers within what the model can answer
    (ValueError naming the first one that is not)."""
    for f in a.freqs:
        check_range("--freqs", f, 1e-3, MAX_FREQUENCY_HZ)
    check_range("--bx", a.bx, -MAX_FIELD_T, MAX_FIELD_T)
    check_range("--by", a.by, -MAX_FIELD_T, MAX_FIELD_T)
    check_range("--rtol", a.rtol, 1e-13, 1e-2)
    if a.periods is not None and not 1 <= a.periods <= 100000:
        raise ValueError(f"--periods: {a.periods} is outside [1, 100000]")
    if a.steady is not None and a.periods is not None and not 1 <= a.steady <= a.periods:
        raise ValueError(f"--steady: {a.steady} must be in [1, --periods]")
    check_runner_args(a)
    for name in ("wall_height", "side_wall"):
        v = getattr(a, name)
        if v is not None:
            check_range("--" + name.replace("_", "-"), v, -1.0, 1.0)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mml-sweep", description="frequency sweep (eq. 11)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--preset", default="table1", help="table1 | multilayer | central_joint | two_link")
    g.add_argument("--params", help="JSON swimmer file (SwimmerParams.to_dict)")
    ap.add_argument("--freqs", type=float, nargs="+", default=DEFAULT_FREQS)
    ap.add_argument("--bx", type=float, default=0.01, help="T")
    ap.add_argument("--by", type=float, default=0.01, help="T")
    ap.add_argument("--rtol", type=float, default=1e-7)
    ap.add_argument("--periods", type=int, default=None,
                    help="periods simulated (default: default_periods of each frequency)")
    ap.add_argument("--steady", type=int, default=None,
                    help="of them, the last ones averaged (with --periods)")
    ap.add_argument("--hydro", choices=HYDRO, default=None,
                    help="hydrodynamics: rft (free space, the paper), wall (near-wall RFT: "
                         "--wall-height and/or --side-wall), stokeslet (hydrodynamic "
                         "interactions, regularised Stokeslets; slow). Default: rft, or wall "
                         "when a wall is given")
    ap.add_argument("--wall-height", type=float, default=None, metavar="H",
                    help="a plane no-slip wall parallel to the swimming plane, H metres below "
                         "the swimmer's axis (mml_sim.model.walls: Katz et al. tail, lubrication/Faxen head)")
    ap.add_argument("--side-wall", type=float, default=None, metavar="Y",
                    help="a plane wall perpendicular to the swimming plane, the line y = Y "
                         "(m), fluid above it (mml_sim.model.forces.SideWall)")
    add_stokeslet_args(ap)
    ap.add_argument("--swimmers", nargs="+", default=None, metavar="NAME[@x,y]",
                    help="several swimmers under one field: presets or JSON files, each "
                         "optionally @x,y (um) for its head's start (default 200 um apart "
                         "along y); coupled with --hydro stokeslet")
    add_study_args(ap, out=True)
    ap.add_argument("--json", action="store_true", help="JSON (SI units) instead of a table")
    return ap


def main(argv=None):
    ap = _parser()
    a = ap.parse_args(argv)
    try:
        check_study_args(a)
        p = load_params(a.params) if a.params else preset(a.preset)
        walls = a.wall_height is not None or a.side_wall is not None
        hydro = {"hydro": a.hydro or ("wall" if walls else "rft"),
                 "wall_height_m": a.wall_height, "side_wall_y_m": a.side_wall}
        hydro.update(stokeslet_options(a, hydro["hydro"]))
        swimmers = None
        if a.swimmers:
            swimmers = []
            for k, spec in enumerate(a.swimmers):
                sp, xy = parse_swimmer(spec)
                swimmers.append((sp, xy if xy is not None else (0.0, 200e-6 * k)))
        t0 = time.perf_counter()
        # a bar on a terminal; else a line per point (nothing with --json)
        tty = sys.stderr.isatty()

        def prog(i, n, r):
            if not tty and not a.json:
                print(f"[{i}/{n}] {r['frequency_hz']:g} Hz: {r['steady_m'] * 1e6:.4f} "
                      f"um/cycle ({r['wall_s']:.1f} s)", file=sys.stderr, flush=True)
        if (a.periods is None) != (a.steady is None):
            raise ValueError("--periods and --steady go together")
        per = (a.periods, a.steady) if a.periods is not None else None
        failed = None
        with study_from_args(a, quiet=True if a.json else None) as st:
            st.note(tool="mml-sweep", argv=sys.argv[1:] if argv is None else list(argv),
                    planned={"sweep.point": len(set(a.freqs))})
            try:
                rows = sweep(p, a.freqs, a.bx, a.by, None, a.rtol, prog, per, hydro, swimmers,
                             study=st)
            except StudyFailed as exc:
                rows, failed = exc.rows, exc.failures
    except ValueError as exc:
        print(f"mml-sweep: {exc}", file=sys.stderr)
        return 2
    if failed:
        for f in failed:
            print(f"mml-sweep: {f['what']}: {f['status']}: {f['error']}", file=sys.stderr)
    if a.json:
        print(json.dumps({"swimmer": p.to_dict() if swimmers is None else
                          [sp.to_dict() for sp, _ in swimmers], "hydro": hydro,
                          "bx_t": a.bx, "by_t": a.by, "results": rows,
                          "failed": failed or []}, indent=1))
    else:
        who = p.name if swimmers is None else ", ".join(sp.name for sp, _ in swimmers)
        print(f"# {who}: Bx = {a.bx} T, By = {a.by} T; hydro {hydro['hydro']}; x_1, steady = "
              f"last periods (see default_periods); {time.perf_counter() - t0:.1f} s")
        print(table(rows))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
