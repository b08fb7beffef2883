"""``mml-optimize`` (``ros2 run mml_sim optimize``): the fastest magneto-elastic
tail under stated constraints -- the paper's question (can multilayers propel
sperm-like swimmers?) answered over the whole design space instead of three
hand-picked designs.

    mml-optimize [--seed 1] [--budget 3000] [--out optimum/] [--objective speed]
                 [--free frequency,ratio,segments,length] [--profile-points 5] [--jobs 2]
                 [--report reproduce/report.md] [--waveform-budget 400]

The design space (every bound is a parameter of :class:`Space`, printed in
the output):

* the tail's Permalloy thickness along its length, a piecewise-linear
  profile through ``profile_points`` control points, each in [0, t_max]
  (t_max = Table 1's t = 100 nm, the thickest magnetic layer of the paper);
  it sets each segment's moment M_i = Ms t_i w (Table 1's M = Ms t w) and,
  with the coating, its bending stiffness;
* an aluminium coating of thickness c in [0, c_max] on both faces (the
  multilayer of the Discussion has c = 25 nm on a 50 nm core; c_max =
  50 nm), with (EJ)_eff = w/12 (E1 t^3 + 8 E2 ((t/2 + c)^3 - (t/2)^3)), the
  Discussion's formula, which is Table 1's E t^3 w / 12 at c = 0;
* up to ``max_uncoated`` uncoated joints (the central-joint design removes
  the coating over one segment length around a joint): where, and how many;
* the number of tail segments and the tail length (fixed at 10 x 10 um
  unless freed), the driving frequency (free by default) and the field ratio
  By/Bx (free with ``--free ratio``) under the coil limit |B| <= the paper's
  field, sqrt(Bx^2 + By^2) = 14.1 mT at the peak of eq. 11;
* the head as in Table 1.

Joint springs follow the central-joint preset's mapping: joint j stands for
one segment length of tail centred on it, and the half-segments on either
side add compliances, kappa_j = 1 / ((l/2) / EJ_{j-1} + (l/2) / EJ_j) (the
head joint takes the first tail segment's EJ, as eq. 2 does).  With a
uniform profile this reproduces the three paper designs exactly (tested).

Constraints, as penalties on the objective (each stated in result.json):

* every segment at least ``min_thickness`` thick in total (t + 2c >= 50 nm:
  a free-standing film thinner than the multilayer's core is not handled in
  fabrication), and the bare film of an uncoated joint too;
* the largest joint angle over the steady cycle <= ``max_joint_rad``
  (0.5 rad): the chain of rigid 10 um links stands for a continuous
  elastic tail, and at 0.5 rad per joint the chord of a constant-curvature
  arc is 1.0 % shorter than the arc (sin(x/2) / (x/2)); beyond that the
  discrete model, and the small-deflection RFT drag, lose their footing;
* the slowest relaxation (the body's alignment with the mean field, 26.7 ms
  for Table 1) <= ``max_relaxation_s`` (0.2 s): slower swimmers lag a
  steering field by more than 0.1 rad at the controller's 0.5 rad/s.

The objective is one steady speed (or displacement per cycle) at one
frequency: the swimmer from the straight start, 10 slowest relaxation times
of transient (:func:`~mml_sim.model.analysis.default_periods`), then 4 or 5 steady periods, measured at the
head's free end as docs/science.md defines it.  The global stage is scipy's
``differential_evolution`` (seeded, ``workers`` = the cores, deferred
updating, so the result depends on the seed only), then Powell's method
polishes the continuous variables with the discrete ones fixed (gradients
by finite differences do not pay here: the adaptive integrator makes the
objective piecewise smooth at the 1e-6 level).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from mml_msgs_py.files import check_range, writable_dir, writable_file

from ..model import SwimmerParams
from ..model.params import central_joint, multilayer, table1
from .design_space import Space, build_layers, decode, objective_unit, segment_profile, vector_of
from .optimize_report import BEGIN, END, plots, report_section, table_md
from .report import insert_section
from .steady import MAX_TURN_PER_PERIOD, evaluate
from .runner import (Study, add_study_args, check_study_args, given_or_new, progress_bar,
                     study_from_args)
from .waveform_study import optimise_waveform



# what a failed evaluation scores (worse than any infeasible design: those
# score below 50 + penalties of order 100)
FAILED_OBJECTIVE = 1.0e4


def space_from(d: dict) -> Space:
    """A Space from its asdict (tuples read back as lists from JSON)."""
    return Space(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def objective_task(x, space: dict, rtol: float) -> float:
    """objective() as a study evaluation (a pure function of JSON inputs)."""
    return float(objective(np.array(x, dtype=float), space_from(space), rtol))


def evaluate_task(params: dict, frequency_hz: float, bx_t: float, by_t: float,
                  rtol: float) -> dict:
    return evaluate(SwimmerParams.from_dict(params), frequency_hz, bx_t, by_t, rtol)


def polish_task(x, f_start: float, space: dict, rtol: float, budget: int) -> dict:
    """Powell on the continuous variables from ``x`` (whose objective is
    ``f_start``), the discrete ones held (one local polish: a study
    evaluation of its own)."""
    from scipy.optimize import minimize
    sp = space_from(space)
    x = np.array(x, dtype=float)
    bounds, _ = sp.bounds()
    mask = sp.continuous()
    lo = np.array([b[0] for b in bounds], dtype=float)[mask]
    hi = np.array([b[1] for b in bounds], dtype=float)[mask]
    n = [0]

    def sub(z):
        n[0] += 1
        xx = x.copy()
        xx[mask] = np.clip(z, lo, hi)
        return objective(xx, sp, rtol)
    res = minimize(sub, x[mask], method="Powell", bounds=list(zip(lo, hi)),
                   options={"maxfev": budget, "xtol": 1e-4, "ftol": 1e-6})
    if res.fun < f_start:
        x[mask] = np.clip(res.x, lo, hi)
    return {"x": [float(v) for v in x], "fun": float(min(res.fun, f_start)), "nfev": n[0]}


def objective(x, space: Space, rtol: float = 1e-5) -> float:
    """What differential evolution minimises: minus the speed (um/s) or the
    displacement per cycle (um), plus penalties for broken constraints."""
    d = decode(x, space)
    pen = 100.0 * d.violation
    r = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol,
                 max_relaxation_s=space.max_relaxation_s)
    if not r["evaluated"]:
        return 50.0 + pen + min(50.0, r["relaxation_s"])
    val = r["speed_m_s"] * 1e6 if space.objective == "speed" else abs(r["steady_m"]) * 1e6
    pen += 100.0 * max(0.0, r["max_joint_rad"] - space.max_joint_rad)
    pen += 100.0 * max(0.0, abs(r["turn_per_period_rad"]) - MAX_TURN_PER_PERIOD)
    return -val + pen


# ------------------------------------------------------------ paper designs
def paper_designs() -> dict:
    """The paper's three designs with the field of eq. 11 (Bx = By = 10 mT)."""
    return {"table1": table1(), "multilayer": multilayer(), "central_joint": central_joint()}


def best_frequency(params: SwimmerParams, bx_t: float, by_t: float, lo: float, hi: float,
                   objective_name: str = "speed", n_scan: int = 13, rtol: float = 1e-5,
                   study: Study | None = None) -> dict:
    """A design's best frequency in [lo, hi]: a log scan (in parallel), then
    a bounded Brent refinement around the best scan point (one evaluation
    of the study)."""
    pd = params.to_dict()
    fs = np.geomspace(lo, hi, n_scan)
    with given_or_new(study, jobs=1) as st:
        rows = _evaluations(st, pd, [float(f) for f in fs], bx_t, by_t, rtol)
        k = int(np.argmax([_val(r, objective_name) for r in rows]))
        rec = st.call("optimize.best_frequency", refine_task, {
            "params": pd, "bx_t": bx_t, "by_t": by_t, "lo": float(fs[max(0, k - 1)]),
            "hi": float(fs[min(n_scan - 1, k + 1)]), "objective_name": objective_name,
            "rtol": rtol})
    if not rec.ok:
        raise RuntimeError(f"{params.name}: the best-frequency refinement {rec.status}: "
                           f"{rec.error}")
    best = rec.outputs
    if _val(rows[k], objective_name) > _val(best, objective_name):
        best = rows[k]
    return {"best": best, "scan": rows}


def _val(r: dict, objective_name: str) -> float:
    return r["speed_m_s"] if objective_name == "speed" else abs(r["steady_m"])


def refine_task(params: dict, bx_t: float, by_t: float, lo: float, hi: float,
                objective_name: str, rtol: float) -> dict:
    """Brent's bounded search of the best frequency in [lo, hi] (log scale)."""
    from scipy.optimize import minimize_scalar
    p = SwimmerParams.from_dict(params)
    res = minimize_scalar(lambda u: -_val(evaluate(p, math.exp(u), bx_t, by_t, rtol),
                                          objective_name),
                          bounds=(math.log(lo), math.log(hi)), method="bounded",
                          options={"xatol": 1e-3})
    return evaluate(p, math.exp(res.x), bx_t, by_t, rtol)


def _evaluations(study: Study, pd: dict, freqs, bx_t, by_t, rtol) -> list[dict]:
    """evaluate() of one design at several frequencies, through the study."""
    recs = study.map("optimize.evaluate", evaluate_task,
                     [{"params": pd, "frequency_hz": f, "bx_t": bx_t, "by_t": by_t,
                       "rtol": rtol} for f in freqs], bar=False)
    bad = [r for r in recs if not r.ok]
    if bad:
        raise RuntimeError(f"{len(bad)} evaluations failed: {bad[0].status}: {bad[0].error}")
    return [r.outputs for r in recs]


# ---------------------------------------------------------------- the search
def _obj_vec(x, space, rtol):
    return objective(x, space, rtol)


def optimise(space: Space, seed: int = 1, budget: int = 3000, jobs: int | None = None,
             rtol: float = 1e-5, log=sys.stderr, study: Study | None = None,
             polish_starts: int = 1) -> dict:
    """Differential evolution (85 % of the budget), then Powell on the
    continuous variables (the rest), from the best ``polish_starts``
    distinct members of the last population, in parallel.  The evaluations
    run where ``study`` puts them (default a local pool of ``jobs``).
    Returns x, value, history, counts."""
    from scipy.optimize import differential_evolution
    bounds, integ = space.bounds()
    ndim = len(bounds)
    popsize = max(5, min(15, budget // (ndim * 20)))
    pop = popsize * ndim
    de_budget = int(0.85 * budget)
    maxiter = max(1, de_budget // pop - 1)
    sd = asdict(space)
    best_per_gen: list = []
    t0 = time.perf_counter()
    with given_or_new(study, jobs=jobs) as st:
        st.note(planned={"optimize.objective": pop * (maxiter + 1)})
        prog = progress_bar(maxiter + 1, "generations", st.quiet, log)

        def cb(intermediate_result):
            best_per_gen.append(float(intermediate_result.fun))
            prog.set_postfix_str(f"best {-best_per_gen[-1]:.3f}")
            prog.update(1)
        workers = st.scipy_map("optimize.objective", objective_task,
                               lambda x: {"x": [float(v) for v in x], "space": sd,
                                          "rtol": rtol}, FAILED_OBJECTIVE)
        try:
            de = differential_evolution(_obj_vec, bounds, args=(space, rtol), seed=seed,
                                        maxiter=maxiter, popsize=popsize, tol=0.0, atol=0.0,
                                        integrality=integ, polish=False,
                                        init="latinhypercube", updating="deferred",
                                        workers=workers, callback=cb)
        finally:
            prog.close()
        de_nfev = int(de.nfev)
        x = np.array(de.x, dtype=float)
        f_de = float(de.fun)
        # the polishes: the continuous variables, the discrete ones held
        polish_budget = max(0, budget - de_nfev)
        n_polish, f_best, polishes = 0, f_de, []
        if polish_budget > 2 * space.continuous().sum():
            starts = _polish_starts(de, polish_starts)
            recs = st.map("optimize.polish", polish_task,
                          [{"x": [float(v) for v in de.population[k]],
                            "f_start": float(de.population_energies[k]), "space": sd,
                            "rtol": rtol, "budget": polish_budget // len(starts)}
                           for k in starts], desc="polish", bar=len(starts) > 1)
            for rec in recs:
                if not rec.ok:
                    polishes.append({"status": rec.status, "error": rec.error})
                    continue
                polishes.append({"status": "ok", "fun": rec.outputs["fun"]})
                n_polish += rec.outputs["nfev"]
                if rec.outputs["fun"] < f_best:
                    x, f_best = np.array(rec.outputs["x"]), rec.outputs["fun"]
    return {"x": x, "fun": f_best, "fun_de": f_de, "history": best_per_gen,
            "nfev_de": de_nfev, "nfev_polish": n_polish, "wall_s": time.perf_counter() - t0,
            "generations": len(best_per_gen), "popsize": popsize, "polishes": polishes}


def _polish_starts(de, n: int) -> list[int]:
    """Indices of the best ``n`` distinct members of the last population
    (the best first: with n = 1 the polish starts from de.x)."""
    order = np.argsort(de.population_energies, kind="stable")
    out: list[int] = []
    for k in order:
        if all(not np.array_equal(de.population[k], de.population[j]) for j in out):
            out.append(int(k))
        if len(out) == n:
            break
    return out


def sensitivity(x, space: Space, rtol: float = 1e-5, rel: float = 0.10) -> list[dict]:
    """Speed at +-10 % of each physical quantity of the optimum (each
    profile point's thickness, the coating, and the freed frequency, field
    angle and length), as a fabrication error would make it: computed also
    where it leaves the design's bounds (flagged ``*_outside``)."""
    d0 = decode(x, space)
    base = evaluate(d0.params, d0.frequency_hz, d0.bx_t, d0.by_t, rtol)["speed_m_s"]
    names = {"coat": "Al coating", "log_frequency_hz": "frequency",
             "ratio_rad": "field angle atan(By/Bx)", "tail_length_m": "tail length"}
    out = []
    for i, (name, lo, hi, integer) in enumerate(space.slots()):
        if integer or name.startswith("uncoated"):
            continue
        label = names.get(name, f"Permalloy t at profile point {name[1:]}")
        row = {"variable": label}
        for sgn, key in ((-1, "minus_10pct"), (1, "plus_10pct")):
            xx = np.array(x, dtype=float)
            if name == "log_frequency_hz":
                xx[i] += math.log(1 + sgn * rel)
            else:
                xx[i] *= 1 + sgn * rel
            over = (name.startswith("t") and name[1:].isdigit() or name == "coat") and xx[i] > 1.0
            if over:                                # decode clips at the bound: scale instead
                xx[i] = 1.0
            d = decode(xx, space)
            if over:
                k = int(name[1:]) if name != "coat" else None
                scale = 1 + sgn * rel
                if k is None:
                    p = build_layers(d.thickness_m, x[i] * space.coat_max_m * scale, d.uncoated,
                                     float(d.params.lengths[1:].sum()))
                else:
                    prof = np.array([x[j] for j in range(space.profile_points)]) * space.t_max_m
                    prof[k] *= scale
                    p = build_layers(segment_profile(prof, d.thickness_m.size), d.coat_m,
                                     d.uncoated, float(d.params.lengths[1:].sum()))
                d = replace(d, params=p)
            row[key + "_outside"] = bool(over or d.violation > 1e-3)
            r = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol)
            row[key] = (r["speed_m_s"] - base) / base if base else math.nan
        out.append(row)
    return out


def reevaluate_with_sweep(best_json: Path, frequency_hz: float, bx_t: float, by_t: float,
                          periods: tuple[int, int], rtol: float = 1e-7) -> dict:
    """The optimum's speed from its JSON by ``mml-sweep`` in a separate
    process (the same periods), as the honesty check asks."""
    cmd = [sys.executable, "-m", "mml_sim.studies.sweep", "--params", str(best_json), "--freqs",
           repr(float(frequency_hz)), "--bx", repr(float(bx_t)), "--by", repr(float(by_t)),
           "--periods", str(periods[0]), "--steady", str(periods[1]), "--rtol", repr(rtol),
           "--jobs", "1", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"mml-sweep failed ({r.returncode}): {r.stderr.strip()}")
    row = json.loads(r.stdout)["results"][0]
    return {"command": " ".join(["mml-sweep"] + cmd[3:]), "speed_m_s": abs(row["speed_m_s"]),
            "steady_m": row["steady_m"]}


def run(space: Space, out: Path, seed: int = 1, budget: int = 3000, jobs: int | None = None,
        rtol: float = 1e-5, waveform_budget: int = 400, report: Path | None = None,
        log=sys.stderr, study: Study | None = None, polish_starts: int = 1) -> dict:
    """The whole study: search, paper designs, check, sensitivity, plots.
    The evaluations run where ``study`` puts them and are kept in its store
    (default: a local pool of ``jobs``, the store in ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    with given_or_new(study, jobs=jobs, out=out) as st:
        return _run(space, out, seed, budget, rtol, waveform_budget, report, log, st,
                    polish_starts)


def _run(space, out, seed, budget, rtol, waveform_budget, report, log, study, polish_starts):
    jobs = study.workers
    study.note(tool="mml-optimize", best=[["optimize.objective", None],
                                          ["optimize.polish", "fun"]],
               best_label="objective (minus the speed in um/s or the displacement per "
                          "cycle in um, plus penalties)")
    t_all = time.perf_counter()
    # the cost of one evaluation, measured on Table 1's tail in the space
    x_t1 = vector_of(space, np.ones(space.profile_points), 0.0)
    ev = []
    for _ in range(5):
        t0 = time.perf_counter()
        objective(x_t1, space, rtol)
        ev.append(time.perf_counter() - t0)
    search = optimise(space, seed, budget, None, rtol, log, study, polish_starts)
    d = decode(search["x"], space)
    key, scale, unit = objective_unit(space)
    opt = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol)
    opt["value"] = abs(opt[key]) * scale
    opt["design"] = d.describe()
    # the paper's designs at their own best frequency, the optimum's field
    flo, fhi = space.frequency_hz if space.frequency_hz[1] > space.frequency_hz[0] else \
        (0.5 * space.frequency_hz[0], 2 * space.frequency_hz[0])
    paper, curves = {}, {}
    for name, p in paper_designs().items():
        if space.frequency_hz[1] > space.frequency_hz[0]:
            bf = best_frequency(p, d.bx_t, d.by_t, flo, fhi, space.objective, rtol=rtol,
                                study=study)
            r, curves[name] = bf["best"], bf["scan"]
        else:
            r = evaluate(p, space.frequency_hz[0], d.bx_t, d.by_t, rtol)
            curves[name] = _evaluations(study, p.to_dict(),
                                        [float(f) for f in np.geomspace(flo, fhi, 13)],
                                        d.bx_t, d.by_t, rtol)
        r["value"] = abs(r[key]) * scale
        paper[name] = r
    curves["optimum"] = _evaluations(study, d.params.to_dict(),
                                     [float(f) for f in np.geomspace(flo, fhi, 13)],
                                     d.bx_t, d.by_t, rtol)
    best_json = out / "best.json"
    best_json.write_text(json.dumps(d.params.to_dict(), indent=1))
    chk = reevaluate_with_sweep(best_json, d.frequency_hz, d.bx_t, d.by_t, tuple(opt["periods"]))
    chk["relative_difference"] = (chk["speed_m_s"] - opt["speed_m_s"]) / opt["speed_m_s"]
    sens = sensitivity(search["x"], space, rtol)
    n_search = search["nfev_de"] + search["nfev_polish"]
    wf = optimise_waveform(d.params, d.frequency_hz, budget=waveform_budget, seed=seed,
                           jobs=jobs, rtol=rtol, study=study) if waveform_budget > 0 else None
    sp = asdict(space)
    result = {"seed": seed, "budget": budget, "jobs": jobs, "rtol": rtol,
              "space": sp, "free": space.free(), "labels": space.labels(),
              "x": [float(v) for v in search["x"]],
              "evaluation_s": {"median": float(np.median(ev)), "max": float(np.max(ev)),
                               "search_mean": search["wall_s"] * jobs / max(1, n_search)},
              "search": {k: v for k, v in search.items() if k != "x"},
              "optimum": opt, "paper": paper, "reevaluated": chk, "sensitivity": sens,
              "waveform": wf, "wall_s": time.perf_counter() - t_all,
              "units": "SI (m, s, T, rad); value: " + unit}
    result["search"]["history"] = [float(v) for v in search["history"]]
    evals = None
    if study.store is not None:
        evals = [r.outputs if r.ok else FAILED_OBJECTIVE
                 for r in study.store.records("optimize.objective")]
        result["search"]["stored_evaluations"] = len(evals)
    result["files"] = plots(out, result, curves, evals)
    (out / "result.json").write_text(json.dumps(result, indent=1, default=_json_default))
    section = report_section(result, os.path.relpath(out, report.parent) if report else ".")
    (out / "report_section.md").write_text(section + "\n")
    if report is not None:
        insert_section(report, section, BEGIN, END)
    return result


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mml-optimize", description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--budget", type=int, default=3000, help="objective evaluations")
    ap.add_argument("--out", default="optimum", help="folder for best.json, result.json, plots")
    ap.add_argument("--objective", choices=("speed", "displacement"), default="speed")
    ap.add_argument("--free", default="frequency",
                    help="comma list of frequency, ratio, segments, length (default: frequency)")
    ap.add_argument("--profile-points", type=int, default=5,
                    help="control points of the thickness profile (as many as tail segments: "
                         "one thickness per segment)")
    ap.add_argument("--frequency", type=float, default=8.0,
                    help="the driving frequency when it is not free (Hz)")
    add_study_args(ap)
    ap.add_argument("--polish-starts", type=int, default=1,
                    help="local polishes, in parallel, from the best distinct members of "
                         "the last population")
    ap.add_argument("--rtol", type=float, default=1e-5)
    ap.add_argument("--waveform-budget", type=int, default=400,
                    help="evaluations for the waveform study (0: skip)")
    ap.add_argument("--report", default=None, help="a Markdown report to put the section in")
    return ap


def main(argv=None) -> int:
    ap = _parser()
    a = ap.parse_args(argv)
    try:
        writable_dir(a.out)
        if a.report:
            writable_file(a.report)
        check_range("--rtol", a.rtol, 1e-12, 1e-2)
        if not 1 <= a.profile_points <= 50:
            raise ValueError(f"--profile-points: {a.profile_points} is outside [1, 50]")
        check_study_args(a)
        if not 1 <= a.polish_starts <= 64:
            raise ValueError(f"--polish-starts: {a.polish_starts} is outside [1, 64]")
        if not 0 <= a.waveform_budget <= 10**6:
            raise ValueError(f"--waveform-budget: {a.waveform_budget} is outside [0, 1e6]")
        if not a.budget <= 10**7:
            raise ValueError(f"--budget: {a.budget} is more than 1e7 evaluations")
    except ValueError as exc:
        print(f"mml-optimize: {exc}", file=sys.stderr)
        return 2
    free = {s.strip() for s in a.free.split(",") if s.strip()}
    unknown = free - {"frequency", "ratio", "segments", "length"}
    if unknown:
        print(f"mml-optimize: --free: unknown {sorted(unknown)}", file=sys.stderr)
        return 2
    if a.budget < 50:
        print("mml-optimize: --budget: at least 50 evaluations", file=sys.stderr)
        return 2
    kw = {"objective": a.objective, "profile_points": a.profile_points}
    if "frequency" not in free:
        if not (0 < a.frequency <= 1000.0):
            print("mml-optimize: --frequency: must be in (0, 1000] Hz", file=sys.stderr)
            return 2
        kw["frequency_hz"] = (a.frequency, a.frequency)
    if "ratio" in free:
        kw["ratio_rad"] = (math.radians(10.0), math.radians(80.0))
    if "segments" in free:
        kw["n_segments"] = (5, 20)
    if "length" in free:
        kw["tail_length_m"] = (50e-6, 200e-6)
    try:
        space = Space(**kw)
        with study_from_args(a, out=Path(a.out)) as st:
            st.note(argv=sys.argv[1:] if argv is None else list(argv))
            r = run(space, Path(a.out), a.seed, a.budget, None, a.rtol, a.waveform_budget,
                    Path(a.report) if a.report else None, study=st,
                    polish_starts=a.polish_starts)
    except (ValueError, RuntimeError) as exc:
        print(f"mml-optimize: {exc}", file=sys.stderr)
        return 2
    print(table_md(r))
    bestp = max(r["paper"].values(), key=lambda v: v["value"])
    print(f"\ngain over the best paper design: x{r['optimum']['value'] / bestp['value']:.2f}; "
          f"mml-sweep re-evaluation: {100 * r['reevaluated']['relative_difference']:+.3f} %; "
          f"{r['wall_s'] / 60:.1f} min; {Path(a.out) / 'result.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
