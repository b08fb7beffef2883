"""``mml-optimize`` (``ros2 run mml_sim optimize``): the fastest magneto-elastic
tail under stated constraints -- the paper's question (can multilayers propel
sperm-like swimmers?) answered over the whole design space instead of three
hand-picked designs.

    mml-optimize [--seeds 1,2,3,4 | --seed N] [--budget 3000] [--local-budget 400]
                 [--out optimum/] [--objective speed]
                 [--free frequency,ratio,segments,length] [--profile-points 5] [--jobs 2]
                 [--report reproduce/report.md] [--waveform-budget 400]

The design space (every bound is a parameter of :class:`Space`, printed in
the output):

* the tail's Permalloy thickness along its length, a piecewise-linear
  profile through ``profile_points`` control points, each in [0, t_max]
  (t_max = Table 1's t = 100 nm, the thickest magnetic layer of the paper);
  it sets each segment's moment M_i = Ms t_i w (Table 1's M = Ms t w) and,
  with the coating, its bending stiffness;
* an aluminium coating on both faces, none or of a thickness c in
  [c_min, c_max] (c_min = 10 nm: Al in air grows 3-4 nm of native oxide, so
  a film of a few nm is mostly oxide and not a credible coating; the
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

Constraints (each stated in result.json; penalties on the objective in the
global stage, explicit in the local one):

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
head's free end as docs/science.md defines it.  The search, from each of
several seeds: scipy's ``differential_evolution`` on the penalised objective
(seeded, ``workers`` = the cores, deferred updating, so a run depends on its
seed only), then SLSQP with the constraints explicit on the continuous
variables, the discrete ones held (:mod:`.constrained`: a derivative-free
polish of the penalised objective stalls at its kinks).  Each answer gets a
first-order (KKT) check -- the speed's gradient balanced by the active
constraints with non-negative multipliers -- written to result.json, and
the seeds' answers are compared: all within 0.5 % of the best, or the
reason for each that is not.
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
from ..model.medium import add_stokeslet_args, stokeslet_options
from ..model.params import central_joint, multilayer, table1
from .design_space import (Space, build_layers, decode, objective_unit, segment_profile,
                           thickness_violation, vector_of)
from .optimize_report import BEGIN, END, plots, report_section, table_md
from . import constrained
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
                  rtol: float, hydro: dict | None = None) -> dict:
    return evaluate(SwimmerParams.from_dict(params), frequency_hz, bx_t, by_t, rtol,
                    hydro=hydro)


def local_task(x, space: dict, rtol: float, budget: int) -> dict:
    """The constrained local stage (SLSQP, :mod:`.constrained`) from ``x``,
    the discrete variables held: one study evaluation of its own."""
    r = constrained.solve(np.array(x, dtype=float), space_from(space), rtol, budget)
    r["fun"] = -r["value"]
    return r


def objective(x, space: Space, rtol: float = 1e-5) -> float:
    """What differential evolution minimises: minus the speed (um/s) or the
    displacement per cycle (um), plus penalties for broken constraints."""
    d = decode(x, space)
    pen = 100.0 * d.violation
    r = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol,
                 max_relaxation_s=space.max_relaxation_s, hydro=space.medium())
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
                   study: Study | None = None, hydro: dict | None = None) -> dict:
    """A design's best frequency in [lo, hi]: a log scan (in parallel), then
    a bounded Brent refinement around the best scan point (one evaluation
    of the study)."""
    pd = params.to_dict()
    fs = np.geomspace(lo, hi, n_scan)
    with given_or_new(study, jobs=1) as st:
        rows = _evaluations(st, pd, [float(f) for f in fs], bx_t, by_t, rtol, hydro)
        k = int(np.argmax([_val(r, objective_name) for r in rows]))
        rec = st.call("optimize.best_frequency", refine_task, {
            "params": pd, "bx_t": bx_t, "by_t": by_t, "lo": float(fs[max(0, k - 1)]),
            "hi": float(fs[min(n_scan - 1, k + 1)]), "objective_name": objective_name,
            "rtol": rtol, "hydro": dict(hydro or {})})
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
                objective_name: str, rtol: float, hydro: dict | None = None) -> dict:
    """Brent's bounded search of the best frequency in [lo, hi] (log scale)."""
    from scipy.optimize import minimize_scalar
    p = SwimmerParams.from_dict(params)
    res = minimize_scalar(lambda u: -_val(evaluate(p, math.exp(u), bx_t, by_t, rtol,
                                                   hydro=hydro), objective_name),
                          bounds=(math.log(lo), math.log(hi)), method="bounded",
                          options={"xatol": 1e-3})
    return evaluate(p, math.exp(res.x), bx_t, by_t, rtol, hydro=hydro)


def _evaluations(study: Study, pd: dict, freqs, bx_t, by_t, rtol, hydro=None) -> list[dict]:
    """evaluate() of one design at several frequencies (in the medium
    ``hydro``), through the study."""
    recs = study.map("optimize.evaluate", evaluate_task,
                     [{"params": pd, "frequency_hz": f, "bx_t": bx_t, "by_t": by_t,
                       "rtol": rtol, "hydro": dict(hydro or {})} for f in freqs], bar=False)
    bad = [r for r in recs if not r.ok]
    if bad:
        raise RuntimeError(f"{len(bad)} evaluations failed: {bad[0].status}: {bad[0].error}")
    return [r.outputs for r in recs]


# ---------------------------------------------------------------- the search
def _obj_vec(x, space, rtol):
    return objective(x, space, rtol)


def de_plan(space: Space, budget: int) -> tuple[int, int, int]:
    """Differential evolution's population size factor, generations and
    evaluations for a budget."""
    ndim = len(space.bounds()[0])
    popsize = max(5, min(15, budget // (ndim * 20)))
    maxiter = max(1, budget // (popsize * ndim) - 1)
    return popsize, maxiter, popsize * ndim * (maxiter + 1)


def global_stage(space: Space, seed: int, budget: int, rtol: float, log, st: Study) -> dict:
    """Differential evolution on the penalised objective, ``budget``
    evaluations, through the study's workers."""
    from scipy.optimize import differential_evolution
    bounds, integ = space.bounds()
    popsize, maxiter, evaluations = de_plan(space, budget)
    sd = asdict(space)
    best_per_gen: list = []
    t0 = time.perf_counter()
    prog = progress_bar(maxiter + 1, f"seed {seed}: generations", st.quiet, log)

    def cb(intermediate_result):
        best_per_gen.append(float(intermediate_result.fun))
        prog.set_postfix_str(f"best {-best_per_gen[-1]:.3f}")
        prog.update(1)
    workers = st.scipy_map("optimize.objective", objective_task,
                           lambda x: {"x": [float(v) for v in x], "space": sd, "rtol": rtol},
                           FAILED_OBJECTIVE)
    try:
        de = differential_evolution(_obj_vec, bounds, args=(space, rtol), seed=seed,
                                    maxiter=maxiter, popsize=popsize, tol=0.0, atol=0.0,
                                    integrality=integ, polish=False, init="latinhypercube",
                                    updating="deferred", workers=workers, callback=cb)
    finally:
        prog.close()
    return {"seed": seed, "x": np.array(de.x, dtype=float), "fun": float(de.fun),
            "history": best_per_gen, "nfev": int(de.nfev), "popsize": popsize,
            "population": de.population, "energies": de.population_energies,
            "wall_s": time.perf_counter() - t0}


def local_stage(st: Study, space: Space, starts: list, rtol: float, budget: int) -> list[dict]:
    """SLSQP with the constraints explicit from each start (a decision
    vector), in parallel; a failed one is reported with its reason."""
    recs = st.map("optimize.local", local_task,
                  [{"x": [float(v) for v in x], "space": asdict(space), "rtol": rtol,
                    "budget": budget} for x in starts], desc="local", bar=len(starts) > 1)
    return [rec.outputs if rec.ok else {"status": rec.status, "error": rec.error}
            for rec in recs]


def optimise(space: Space, seed: int = 1, budget: int = 3000, jobs: int | None = None,
             rtol: float = 1e-5, log=sys.stderr, study: Study | None = None,
             local_starts: int = 1, local_budget: int = 400,
             local_rtol: float = constrained.LOCAL_RTOL) -> dict:
    """One seed: differential evolution (``budget`` evaluations), then the
    constrained local stage from the best ``local_starts`` distinct members
    of the last population (``local_budget`` evaluations each, at
    ``local_rtol``).  Returns x, value (``fun`` = minus the objective), the
    KKT check, history and counts."""
    t0 = time.perf_counter()
    with given_or_new(study, jobs=jobs) as st:
        run = multistart(space, [seed], budget, rtol, log, st, local_starts, local_budget,
                         local_rtol)["runs"][0]
    run["wall_s"] = time.perf_counter() - t0
    return run


def _assemble(de: dict, locals_: list, wall_s: float) -> dict:
    """One seed's result from its global and local stages: the best feasible
    local answer (or the global stage's point when there is none)."""
    ok = [r for r in locals_ if "value" in r]
    best = max(ok, key=lambda r: (r["kkt"]["feasible"], r["value"]), default=None)
    if best is not None and best["kkt"]["feasible"]:
        x, fun, k = np.array(best["x"]), -best["value"], best["kkt"]
    else:
        x, fun, k = de["x"], de["fun"], None
    return {"seed": de["seed"], "x": x, "fun": fun, "fun_de": de["fun"], "kkt": k,
            "start_kkt": best["start"]["kkt"] if best else None,
            "history": de["history"], "nfev_de": de["nfev"],
            "nfev_local": sum(r.get("nfev", 0) for r in locals_),
            "local": [{k2: v for k2, v in r.items() if k2 not in ("start",)} for r in locals_],
            "wall_s": wall_s, "generations": len(de["history"]), "popsize": de["popsize"]}


def multistart(space: Space, seeds, budget: int, rtol: float, log, study: Study,
               local_starts: int = 1, local_budget: int = 400,
               local_rtol: float = constrained.LOCAL_RTOL) -> dict:
    """:func:`optimise` from several seeds, the local stages of all seeds
    together on the workers.  Returns the runs (one per seed), the best and
    each run's shortfall from it."""
    t0 = time.perf_counter()
    study.note(planned={"optimize.objective": len(seeds) * de_plan(space, budget)[2]})
    des = [global_stage(space, s, budget, rtol, log, study) for s in seeds]
    starts, owner = [], []
    for i, de in enumerate(des):
        for k in _local_starts(de, local_starts):
            starts.append(de["population"][k])
            owner.append(i)
    locals_ = local_stage(study, space, starts, local_rtol, local_budget) \
        if local_budget > 0 else []
    wall = time.perf_counter() - t0
    runs = [_assemble(de, [r for r, o in zip(locals_, owner) if o == i], de["wall_s"])
            for i, de in enumerate(des)]
    b = int(np.argmin([r["fun"] for r in runs]))
    best = -runs[b]["fun"]
    for r in runs:
        r["shortfall"] = (best + r["fun"]) / best if best > 0 else 0.0
    return {"runs": runs, "best": b, "wall_s": wall,
            "spread": max(r["shortfall"] for r in runs)}


def _local_starts(de: dict, n: int) -> list[int]:
    """Indices of the best ``n`` distinct members of the last population
    (the best first)."""
    order = np.argsort(de["energies"], kind="stable")
    out: list[int] = []
    for k in order:
        if all(not np.array_equal(de["population"][k], de["population"][j]) for j in out):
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
    base = evaluate(d0.params, d0.frequency_hz, d0.bx_t, d0.by_t, rtol,
                    hydro=space.medium())["speed_m_s"]
    names = {"coat": "Al coating", "log_frequency_hz": "frequency",
             "ratio_rad": "field angle atan(By/Bx)", "tail_length_m": "tail length"}
    out = []
    for i, (name, lo, hi, integer) in enumerate(space.slots()):
        if integer or name.startswith("uncoated") or (name == "coat" and d0.coat_m == 0.0):
            continue
        label = names.get(name, f"Permalloy t at profile point {name[1:]}")
        row = {"variable": label}
        for sgn, key in ((-1, "minus_10pct"), (1, "plus_10pct")):
            scale = 1 + sgn * rel
            xx = np.array(x, dtype=float)
            if name == "log_frequency_hz":
                xx[i] += math.log(scale)
            elif name not in ("coat",) and not name[1:].isdigit():
                xx[i] *= scale
            d = decode(xx, space)
            over, layers = False, None
            if name == "coat":                      # the coating itself, scaled
                c = d0.coat_m * scale
                over = not space.coat_min_m <= c <= space.coat_max_m
                layers = (d0.thickness_m, c)
            elif name.startswith("t") and name[1:].isdigit():   # one profile point, scaled
                k = int(name[1:])
                prof = np.array([x[j] for j in range(space.profile_points)]) * space.t_max_m
                prof[k] *= scale
                over = prof[k] > space.t_max_m
                layers = (segment_profile(prof, d0.thickness_m.size), d0.coat_m)
            if layers is not None:                  # built as they are, bounds or not
                t, c = layers
                d = replace(d, params=build_layers(t, c, d0.uncoated,
                                                   float(d0.params.lengths[1:].sum())),
                            violation=thickness_violation(space, t, c, d0.uncoated))
            row[key + "_outside"] = bool(over or d.violation > 1e-3)
            r = evaluate(d.params, d.frequency_hz, d.bx_t, d.by_t, rtol, hydro=space.medium())
            row[key] = (r["speed_m_s"] - base) / base if base else math.nan
        out.append(row)
    return out


def reevaluate_with_sweep(best_json: Path, frequency_hz: float, bx_t: float, by_t: float,
                          periods: tuple[int, int], rtol: float = 1e-7,
                          hydro: dict | None = None) -> dict:
    """The optimum's speed from its JSON by ``mml-sweep`` in a separate
    process (the same periods, in the space's medium: its ``--hydro``
    options), as the honesty check asks."""
    cmd = [sys.executable, "-m", "mml_sim.studies.sweep", "--params", str(best_json), "--freqs",
           repr(float(frequency_hz)), "--bx", repr(float(bx_t)), "--by", repr(float(by_t)),
           "--periods", str(periods[0]), "--steady", str(periods[1]), "--rtol", repr(rtol),
           "--jobs", "1", "--json"]
    cmd += sweep_options(hydro or {})
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"mml-sweep failed ({r.returncode}): {r.stderr.strip()}")
    row = json.loads(r.stdout)["results"][0]
    return {"command": " ".join(["mml-sweep"] + cmd[3:]), "speed_m_s": abs(row["speed_m_s"]),
            "steady_m": row["steady_m"]}


def sweep_options(hydro: dict) -> list[str]:
    """mml-sweep's options for a medium (model.medium.build's keywords)."""
    flags = {"wall_height_m": "--wall-height", "side_wall_y_m": "--side-wall",
             "points_per_segment": "--points-per-segment", "head_points": "--head-points"}
    unknown = set(hydro) - set(flags) - {"hydro", "mirror"}
    if unknown:
        raise ValueError(f"hydro: mml-sweep has no option for {sorted(unknown)}")
    out = ["--hydro", hydro["hydro"]] if hydro.get("hydro", "rft") != "rft" else []
    if hydro.get("mirror"):
        out.append("--mirror-head")
    for k, flag in flags.items():
        if k in hydro:
            out += [f"{flag}={hydro[k]!r}"]
    return out


def run(space: Space, out: Path, seeds=(1,), budget: int = 3000, jobs: int | None = None,
        rtol: float = 1e-5, waveform_budget: int = 400, report: Path | None = None,
        log=sys.stderr, study: Study | None = None, local_starts: int = 1,
        local_budget: int = 400) -> dict:
    """The whole study: the search from each seed (global, then the
    constrained local stage), paper designs, check, sensitivity, plots.
    The evaluations run where ``study`` puts them and are kept in its store
    (default: a local pool of ``jobs``, the store in ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    with given_or_new(study, jobs=jobs, out=out) as st:
        return _run(space, out, list(seeds), budget, rtol, waveform_budget, report, log, st,
                    local_starts, local_budget)


SPREAD_TOL = 0.005     # every seed within 0.5 % of the best, or the reason why not


def _why_apart(space: Space, runs: list, b: int) -> list[str]:
    """For each seed further than SPREAD_TOL from the best: why."""
    out = []
    db = decode(runs[b]["x"], space)
    for r in runs:
        if r["shortfall"] <= SPREAD_TOL:
            continue
        d = decode(r["x"], space)
        diff = []
        if (d.coat_m == 0.0) != (db.coat_m == 0.0):
            diff.append("coated" if d.coat_m else "uncoated")
        if d.uncoated != db.uncoated:
            diff.append(f"uncoated joints {d.uncoated or 'none'}")
        if d.thickness_m.size != db.thickness_m.size:
            diff.append(f"{d.thickness_m.size} segments")
        if diff:
            why = "another discrete choice (" + ", ".join(diff) + "): a local optimum of its own"
        elif r["kkt"] is None or not r["kkt"]["ok"]:
            why = "its local stage did not reach a KKT point"
        else:
            why = "the same discrete choice, another KKT point (a second local optimum)"
        out.append(f"seed {r['seed']}: {100 * r['shortfall']:.2f} % below the best: {why}")
    return out


def _run(space, out, seeds, budget, rtol, waveform_budget, report, log, study, local_starts,
         local_budget):
    jobs = study.workers
    study.note(tool="mml-optimize", best=[["optimize.objective", None],
                                          ["optimize.local", "fun"]],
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
    ms = multistart(space, seeds, budget, rtol, log, study, local_starts, local_budget)
    search = ms["runs"][ms["best"]]
    d = decode(search["x"], space)
    key, scale, unit = objective_unit(space)
    hydro = space.medium()                   # what every design swims in
    swim = d.params
    opt = evaluate(swim, d.frequency_hz, d.bx_t, d.by_t, rtol, hydro=hydro)
    opt["value"] = abs(opt[key]) * scale
    opt["design"] = d.describe()
    # the paper's designs at their own best frequency, the optimum's field
    flo, fhi = space.frequency_hz if space.frequency_hz[1] > space.frequency_hz[0] else \
        (0.5 * space.frequency_hz[0], 2 * space.frequency_hz[0])
    paper, curves = {}, {}
    for name, p in paper_designs().items():
        if space.frequency_hz[1] > space.frequency_hz[0]:
            bf = best_frequency(p, d.bx_t, d.by_t, flo, fhi, space.objective, rtol=rtol,
                                study=study, hydro=hydro)
            r, curves[name] = bf["best"], bf["scan"]
        else:
            r = evaluate(p, space.frequency_hz[0], d.bx_t, d.by_t, rtol, hydro=hydro)
            curves[name] = _evaluations(study, p.to_dict(),
                                        [float(f) for f in np.geomspace(flo, fhi, 13)],
                                        d.bx_t, d.by_t, rtol, hydro)
        r["value"] = abs(r[key]) * scale
        paper[name] = r
    curves["optimum"] = _evaluations(study, swim.to_dict(),
                                     [float(f) for f in np.geomspace(flo, fhi, 13)],
                                     d.bx_t, d.by_t, rtol, hydro)
    best_json = out / "best.json"
    best_json.write_text(json.dumps(d.params.to_dict(), indent=1))
    chk = reevaluate_with_sweep(best_json, d.frequency_hz, d.bx_t, d.by_t, tuple(opt["periods"]),
                                hydro=hydro)
    chk["relative_difference"] = (chk["speed_m_s"] - opt["speed_m_s"]) / opt["speed_m_s"]
    sens = sensitivity(search["x"], space, rtol)
    n_search = sum(r["nfev_de"] + r["nfev_local"] for r in ms["runs"])
    wf = optimise_waveform(swim, d.frequency_hz, budget=waveform_budget, seed=seeds[0],
                           jobs=jobs, rtol=rtol, study=study, hydro=hydro) \
        if waveform_budget > 0 else None
    sp = asdict(space)
    seeds_out = []
    for r in ms["runs"]:
        dr = decode(r["x"], space)
        seeds_out.append({"seed": r["seed"], "value": -r["fun"], "value_global": -r["fun_de"],
                          "shortfall": r["shortfall"], "kkt": r["kkt"],
                          "global_point_kkt": r["start_kkt"], "x": [float(v) for v in r["x"]],
                          "design": dr.describe(), "nfev_global": r["nfev_de"],
                          "nfev_local": r["nfev_local"], "local": r["local"],
                          "history": [float(v) for v in r["history"]]})
    result = {"seeds": seeds, "budget": budget, "local_budget": local_budget, "jobs": jobs,
              "rtol": rtol, "local_rtol": constrained.LOCAL_RTOL,
              "space": sp, "free": space.free(), "labels": space.labels(),
              "x": [float(v) for v in search["x"]], "kkt": search["kkt"],
              "evaluation_s": {"median": float(np.median(ev)), "max": float(np.max(ev)),
                               "search_mean": ms["wall_s"] * jobs / max(1, n_search)},
              "search": {"seeds": seeds_out, "best_seed": search["seed"],
                         "spread": ms["spread"], "spread_tolerance": SPREAD_TOL,
                         "within_tolerance": ms["spread"] <= SPREAD_TOL,
                         "apart": _why_apart(space, ms["runs"], ms["best"]),
                         "nfev": n_search, "wall_s": ms["wall_s"],
                         "history": [float(v) for v in search["history"]]},
              "optimum": opt, "paper": paper, "reevaluated": chk, "sensitivity": sens,
              "waveform": wf, "wall_s": time.perf_counter() - t_all,
              "units": "SI (m, s, T, rad); value: " + unit}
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
    ap.add_argument("--seed", type=int, default=None, help="one search from this seed")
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
    ap.add_argument("--seeds", default=None,
                    help="comma list of seeds, one search each (default 1,2,3,4; --seed N: "
                         "that one)")
    ap.add_argument("--local-budget", type=int, default=400,
                    help="evaluations of each constrained local stage (SLSQP; 0: none)")
    ap.add_argument("--local-starts", type=int, default=1,
                    help="local stages per seed, in parallel, from the best distinct members of "
                         "the last population")
    ap.add_argument("--rtol", type=float, default=1e-5)
    ap.add_argument("--wall-height", type=float, default=None, metavar="H",
                    help="optimise near a no-slip wall parallel to the swimming plane at H (m; "
                         "the coverslip, as mml-sweep --hydro wall --wall-height)")
    ap.add_argument("--side-wall", type=float, default=None, metavar="Y",
                    help="optimise along a channel side, the line y = Y (m; the fluid above it, "
                         "as mml-sweep --side-wall)")
    ap.add_argument("--hydro", choices=("rft", "stokeslet"), default="rft",
                    help="stokeslet: optimise with the hydrodynamic interactions (regularised "
                         "Stokeslets, as mml-sweep --hydro stokeslet; ~0.75 s per simulated "
                         "period: give a small budget or a Dask cluster)")
    add_stokeslet_args(ap)
    ap.add_argument("--waveform-budget", type=int, default=400,
                    help="evaluations for the waveform study (0: skip)")
    ap.add_argument("--report", default=None, help="a Markdown report to put the section in")
    return ap


def _seeds(a) -> list[int]:
    if a.seeds is None:
        return [a.seed] if a.seed is not None else [1, 2, 3, 4]
    if a.seed is not None:
        raise ValueError("--seed and --seeds: give one of them")
    try:
        seeds = [int(v) for v in a.seeds.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--seeds: a comma list of integers, got {a.seeds!r}") from None
    if not 1 <= len(seeds) <= 64 or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"--seeds: 1 to 64 distinct non-negative integers, got {a.seeds!r}")
    return seeds


def main(argv=None) -> int:
    ap = _parser()
    a = ap.parse_args(argv)
    try:
        writable_dir(a.out)
        if a.report:
            writable_file(a.report)
        check_range("--rtol", a.rtol, 1e-12, 1e-2)
        if a.wall_height is not None:
            check_range("--wall-height", a.wall_height, 1e-6, 1e-2)
        if not 1 <= a.profile_points <= 50:
            raise ValueError(f"--profile-points: {a.profile_points} is outside [1, 50]")
        check_study_args(a)
        if not 1 <= a.local_starts <= 64:
            raise ValueError(f"--local-starts: {a.local_starts} is outside [1, 64]")
        if not 0 <= a.local_budget <= 10**6:
            raise ValueError(f"--local-budget: {a.local_budget} is outside [0, 1e6]")
        seeds = _seeds(a)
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
    if a.wall_height is not None:
        kw["wall_height_m"] = a.wall_height
    try:
        hydro = stokeslet_options(a, a.hydro)
    except ValueError as exc:
        print(f"mml-optimize: {exc}", file=sys.stderr)
        return 2
    if a.hydro == "stokeslet":
        hydro["hydro"] = "stokeslet"
    if a.side_wall is not None:
        if hydro.get("hydro") == "stokeslet":
            print("mml-optimize: --side-wall with --hydro stokeslet: walls with Stokeslets are "
                  "not modelled", file=sys.stderr)
            return 2
        hydro.update(hydro="wall", side_wall_y_m=a.side_wall)
    if hydro:
        kw["hydro"] = hydro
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
            r = run(space, Path(a.out), seeds, a.budget, None, a.rtol, a.waveform_budget,
                    Path(a.report) if a.report else None, study=st,
                    local_starts=a.local_starts, local_budget=a.local_budget)
    except (ValueError, RuntimeError) as exc:
        print(f"mml-optimize: {exc}", file=sys.stderr)
        return 2
    print(table_md(r))
    bestp = max(r["paper"].values(), key=lambda v: v["value"])
    print("\n" + constrained.describe(r["kkt"]) if r["kkt"] else
          "\nno constrained local stage")
    print(f"seeds {r['seeds']}: the furthest {100 * r['search']['spread']:.2f} % below the best"
          + "".join("\n  " + w for w in r["search"]["apart"]))
    print(f"\ngain over the best paper design: x{r['optimum']['value'] / bestp['value']:.2f}; "
          f"mml-sweep re-evaluation: {100 * r['reevaluated']['relative_difference']:+.3f} %; "
          f"{r['wall_s'] / 60:.1f} min; {Path(a.out) / 'result.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
