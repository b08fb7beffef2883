"""Is the paper's planar stroke stable out of the plane?  Floquet
multipliers of the 3D chain (:mod:`mml_sim.model.chain3d`) about the
periodic planar stroke (issue 29, item 3).

The planar stroke of eq. 11 (B = (Bx, By sin wt)) is periodic in shape: after
the start-up it repeats every period, carried along x.  By the symmetry
z -> -z the out-of-plane perturbations decouple from the in-plane ones at
first order.  They are, for each rigid body, a small rotation about its own
axis (spin, the body's x) and about its in-plane normal (tilt out of the
plane, the body's y), 2B in all, plus a translation along z, which is
neutral (multiplier 1) and moves nothing else.  One column of the
monodromy matrix is one period of the 3D model from the planar cycle's
start with one of those rotations set to ``eps`` (:func:`column`, a study
evaluation, run where the study runner puts it); its multipliers are the
eigenvalues.  |mu| < 1 for all of them: the stroke is stable, and the
largest says by how much a disturbance shrinks per period.

The out-of-plane part of a nearly planar body's rotation R = Rz(theta)
exp([d]) is read from its third row: (-d_y, d_x, 1) to first order; the
odd symmetry makes the finite difference second-order accurate in eps.

``python -m mml_sim.studies.floquet_study --report reproduce/report.md``
writes reproduce/floquet.json, reproduce/floquet.png and the report's
section.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from ..fields import Oscillating
from ..model import ChainModel, integrate
from ..model.chain3d import Chain3D, planar_to_3d, simulate3d
from ..model.params import preset
from .report import insert_section
from .runner import add_study_args, check_study_args, design_sweep, given_or_new, \
    study_from_args

BEGIN = "<!-- mml-floquet: begin (generated; do not edit) -->"
END = "<!-- mml-floquet: end -->"

START_PERIODS = 8       # periods of the planar stroke before the cycle is taken
EPS = 1e-5              # the perturbation (rad)
RTOL = 1e-9


def cycle_start(name: str, frequency_hz: float, periods: int = START_PERIODS):
    """The planar stroke's state at t = periods T (planar core, rtol 1e-11)
    and that time."""
    p = preset(name)
    w = Oscillating(0.01, 0.01, frequency_hz)
    t0 = periods * w.period
    m = ChainModel(p)
    sol = integrate(m, w, (0.0, t0), t_eval=[t0], rtol=1e-11, atol=1e-11)
    return np.asarray(sol.y)[-1], t0


def out_of_plane(model: Chain3D, y) -> np.ndarray:
    """(spin_1, tilt_1, ..., spin_B, tilt_B): each body's rotation out of the
    plane, to first order (rad)."""
    R = model.rotations(y)
    return np.stack([R[:, 2, 1], -R[:, 2, 0]], 1).reshape(-1)


def column(name: str, frequency_hz: float, j: int, eps: float = EPS,
           rtol: float = RTOL) -> dict:
    """One period of the 3D chain from the planar cycle's start with the
    out-of-plane rotation ``j`` (body j // 2; spin if j is even, tilt if
    odd) set to eps: the out-of-plane state after it over eps (a column of
    the monodromy matrix) and z's change over eps."""
    p = preset(name)
    m = Chain3D(p)
    w = Oscillating(0.01, 0.01, frequency_hz)
    y2, t0 = cycle_start(name, frequency_hz)
    y3 = planar_to_3d(m, y2)
    q = y3[3:].reshape(m.n_bodies, 4)
    d = np.zeros(3)
    d[j % 2] = eps
    b = j // 2
    q[b] = (Rotation.from_quat(q[b]) * Rotation.from_rotvec(d)).as_quat()   # body frame
    y3[3:] = q.reshape(-1)
    atol = np.r_[np.full(3, rtol * 1e-4 * float(p.lengths.sum())),
                 np.full(4 * m.n_bodies, rtol * 1e-4)]
    # (scipy's core: its error scale is relative per component, which the
    # out-of-plane rotations of ~1e-12 rad these columns resolve need; the
    # chart core's is one absolute scale per rotation)
    s = simulate3d(m, w, y3, (t0, t0 + w.period), t_eval=[t0 + w.period], rtol=rtol,
                   atol=atol, core="scipy")
    yT = s.y[:, -1]
    return {"column": (out_of_plane(m, yT) / eps).tolist(), "dz_m": float(yT[2] / eps),
            "nfev": m.nfev}


def multipliers(name: str, frequency_hz: float = 8.0, study=None, jobs=None) -> dict:
    """The monodromy matrix of the out-of-plane rotations and its
    eigenvalues, sorted by modulus (largest first)."""
    nb = Chain3D(preset(name)).n_bodies
    work = [{"name": name, "frequency_hz": float(frequency_hz), "j": j} for j in range(2 * nb)]
    t = time.time()
    with given_or_new(study, jobs=jobs) as st:
        recs = st.map("floquet.column", column, work, desc=f"{name} monodromy")
    bad = [r for r in recs if not r.ok]
    if bad:
        raise RuntimeError(f"{name}: {bad[0].status}: {bad[0].error}")
    M = np.array([r.outputs["column"] for r in recs]).T
    mu = np.linalg.eigvals(M)
    mu = mu[np.argsort(-np.abs(mu))]
    return {"design": name, "frequency_hz": float(frequency_hz), "eps": EPS, "rtol": RTOL,
            "start_periods": START_PERIODS, "monodromy": M.tolist(),
            "multipliers_re": mu.real.tolist(), "multipliers_im": mu.imag.tolist(),
            "largest": float(np.abs(mu[0])), "dz_per_rad_m": [r.outputs["dz_m"] for r in recs],
            "column_s": float(np.mean([r.wall_s for r in recs])), "wall_s": time.time() - t}


def direct_decay(name: str, frequency_hz: float = 8.0, periods: int = 4, tilt: float = 1e-3,
                 rtol: float = RTOL) -> list[float]:
    """The check by direct simulation: from the planar cycle's start with
    every body tilted by ``tilt``, the largest out-of-plane rotation at the
    end of each period (the ratio of successive values tends to the largest
    multiplier's modulus)."""
    p = preset(name)
    m = Chain3D(p)
    w = Oscillating(0.01, 0.01, frequency_hz)
    y2, t0 = cycle_start(name, frequency_hz)
    y3 = planar_to_3d(m, y2)
    q = Rotation.from_quat(y3[3:].reshape(m.n_bodies, 4)) * Rotation.from_rotvec([0, tilt, 0])
    y3[3:] = q.as_quat().reshape(-1)
    tt = t0 + np.arange(periods + 1) * w.period
    atol = np.r_[np.full(3, rtol * 1e-4 * float(p.lengths.sum())),
                 np.full(4 * m.n_bodies, rtol * 1e-4)]
    s = simulate3d(m, w, y3, (tt[0], tt[-1]), t_eval=tt, rtol=rtol, atol=atol, core="scipy")
    return [float(np.abs(out_of_plane(m, s.y[:, k])).max()) for k in range(len(tt))]


SWEEP_HZ = (2.0, 4.0, 8.0, 16.0, 24.0, 32.0, 48.0)


FLOOR = 1e-10     # below this an out-of-plane rotation is the integration's noise (atol 1e-13)


def decay_point(name: str, frequency_hz: float, periods: int = 4) -> dict:
    """A study evaluation: :func:`direct_decay` and the largest multiplier's
    modulus it measures, the ratio of the last two periods still above the
    noise floor ("previous": the ratio before them, if any; "bound": the
    first period's ratio only, faster modes and all, when the disturbance
    is below the floor after two)."""
    d = direct_decay(name, frequency_hz, periods)
    k = max(i for i in range(len(d)) if d[i] > FLOOR)
    out = {"direct": d, "bound": k < 2}
    if k < 1:
        out.update(largest=FLOOR / d[0], previous=None)
    else:
        out.update(largest=d[k] / d[k - 1], previous=d[k - 1] / d[k - 2] if k >= 2 else None)
    return out


def sweep(designs, freqs=SWEEP_HZ, study=None, jobs=None) -> dict:
    """The largest out-of-plane multiplier of each design's stroke against
    the frequency, by direct simulation (one evaluation per point)."""
    return design_sweep("floquet.decay", decay_point, designs, freqs, study, jobs, "sweep")


def rigid_rate(name: str, bx_t: float = 0.01) -> float:
    """m Bx / zeta (1/s): how fast the straight swimmer, tilted out of the
    plane, turns back to the field's mean direction.  m is the tail's whole
    moment (eqs. 6-7), zeta the RFT drag for a rotation out of the plane
    (points move normal to the axis: eta) about the centre of resistance."""
    p = preset(name)
    ends = np.r_[0.0, np.cumsum(p.lengths)]
    a, b = ends[:-1], ends[1:]
    f0 = float(np.sum(p.eta * (b - a)))
    c = float(np.sum(p.eta * (b ** 2 - a ** 2) / 2)) / f0
    zeta = float(np.sum(p.eta * ((b - c) ** 3 - (a - c) ** 3) / 3))
    return float(np.sum(p.magnetization * p.lengths)) * bx_t / zeta


def _settled(r: dict) -> bool:
    """A sweep point whose last two ratios agree to 2 % (the decay has
    reached its slowest mode)."""
    return ("largest" in r and not r["bound"] and bool(r["previous"])
            and abs(r["largest"] / r["previous"] - 1) < 0.02)


def _rows(sweep_rows: dict, freqs, cell) -> list[str]:
    """A markdown row per design, a cell per frequency: ``cell(f, row)``
    (row None where the frequency was not run)."""
    out = []
    for name, rows in sweep_rows.items():
        by = {r["frequency_hz"]: r for r in rows}
        out.append(f"| {name} | " + " | ".join(cell(f, by.get(f)) for f in freqs) + " |")
    return out


def _ratio_cell(f, r) -> str:
    if r is None or "largest" not in r:
        return "-"
    if r["bound"]:
        return f"~{r['largest']:.2g} (1st period)"
    return f"{r['largest']:.3g} ({r['previous']:.3g})"


def report(res: dict, png_rel: str) -> str:
    mono, sw = res["monodromy"], res.get("sweep", {})
    lines = [BEGIN, "", "## Beyond the plane: is the planar stroke stable out of it?", "",
             "`python -m mml_sim.studies.floquet_study --report reproduce/report.md`: the 3D "
             "chain (`model.chain3d`; Table 1's ribbon, 1 um x 0.1 um: out-of-plane bending "
             "100 x kappa, twist 1.44 x kappa) about the periodic planar stroke of eq. 11 "
             f"(10 mT, taken after {START_PERIODS} periods).  The out-of-plane "
             "perturbations (each body's spin about its axis and tilt out of the plane) "
             "decouple from the in-plane ones; the Floquet multipliers are the eigenvalues "
             f"of their monodromy matrix (one period per column, eps = {EPS:g} rad, "
             f"rtol {RTOL:g}).  A translation along z is neutral (multiplier 1) and left out.",
             "", "| design | frequency | largest abs(multiplier) | next three | direct "
             "simulation, decay per period | columns x s each |", "|---|---|---|---|---|---|"]
    for name, d in mono.items():
        mu = np.array(d["multipliers_re"]) + 1j * np.array(d["multipliers_im"])
        nxt = ", ".join(f"{abs(x):.3g}" for x in mu[1:4])
        dd = d.get("direct")
        ratio = f"{dd[-1] / dd[-2]:.4g}" if dd and dd[-2] > 0 else "-"
        lines.append(f"| {name} | {d['frequency_hz']:g} Hz | {abs(mu[0]):.4g} | {nxt} | "
                     f"{ratio} | {len(mu)} x {d['column_s']:.0f} |")
    stable = all(d["largest"] < 1 for d in mono.values())
    lines += ["", ("Every multiplier lies inside the unit circle: the planar stroke is stable "
                   "to out-of-plane disturbances, and a disturbance shrinks at least by the "
                   "largest modulus each period."
                   if stable else "A multiplier lies outside the unit circle: the planar stroke "
                   "is unstable out of the plane."),
              "The direct simulation (every body tilted 1e-3 rad at the cycle's start, "
              "4 periods) shrinks per period by the largest multiplier's modulus once the "
              "faster modes have died out: an independent check of the matrix."]
    if sw:
        freqs = sorted({r["frequency_hz"] for rows in sw.values() for r in rows})
        lines += ["", "Over the sweep (the direct simulation's last period above the noise "
                  f"floor, {FLOOR:g} rad; the one before in brackets, their difference says how "
                  "settled it is; '1st period': the disturbance fell below the floor within "
                  "two periods, and only the first period's ratio, faster modes and all, is "
                  "measured):", "",
                  "| design | " + " | ".join(f"{f:g} Hz" for f in freqs) + " |",
                  "|---|" + "---|" * len(freqs)]
        lines += _rows(sw, freqs, _ratio_cell)
        lines += ["", "As a rate, lambda = -f ln(abs(multiplier)) (1/s; only where the last two "
                  "ratios agree to 2 %): the time the out-of-plane disturbance takes to decay "
                  "does not depend on the frequency, so the multiplier per period, "
                  "exp(-lambda / f), nears 1 only as the period shortens.", "",
                  "| design | " + " | ".join(f"{f:g} Hz" for f in freqs) + " |",
                  "|---|" + "---|" * len(freqs)]
        lines += _rows(sw, freqs, lambda f, r: f"{-f * np.log(r['largest']):.1f}"
                       if r is not None and _settled(r) else "-")
        pred = ", ".join(f"{name} {rigid_rate(name):.1f}" for name in sw)
        lines += ["", "The rate is the swimmer's alignment with the field's mean: the straight "
                  "swimmer tilted out of the plane turns back at m Bx / zeta, m its moment "
                  "and zeta its drag for a rotation out of the plane about its centre of "
                  f"resistance (`floquet_study.rigid_rate`; 1/s): {pred} -- what the high-frequency "
                  "rates tend to, where the stroke is small and the swimmer nearly "
                  "straight; a bending stroke aligns a little faster."]
        worst = max((r["largest"] for rows in sw.values() for r in rows if "largest" in r),
                    default=float("nan"))
        lines += ["", f"The largest modulus over the sweep is {worst:.3g}: "
                  + ("stable at every frequency swept." if worst < 1 else
                     "unstable where it exceeds 1.")]
    lines += ["", f"![largest Floquet multiplier against frequency]({png_rel})", "", END]
    return "\n".join(lines) + "\n"


def plot(res: dict, path) -> None:
    """The largest multiplier against the frequency (the sweep, with the
    monodromy's own values marked) beside exp(-m Bx / (zeta f)), the
    straight swimmer's alignment."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401 (matplotlib.ticker below)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    f = np.geomspace(1.5, 60, 100)
    for k, (name, rows) in enumerate(res.get("sweep", {}).items()):
        col = f"C{k}"
        ok = [r for r in rows if _settled(r)]
        ax.plot([r["frequency_hz"] for r in ok], [r["largest"] for r in ok], "o-", color=col,
                ms=7 - 2 * k, label=f"{name}, direct simulation")
        ax.plot(f, np.exp(-rigid_rate(name) / f), "--", color=col, lw=0.8,
                label=f"{name}, exp(-m Bx / (zeta f))")
    for k, (name, d) in enumerate(res["monodromy"].items()):
        ax.plot([d["frequency_hz"]], [d["largest"]], "kx", ms=9,
                label="monodromy matrix" if k == 0 else None)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(1e-5, 2.0)
    ticks = [2, 4, 8, 16, 32, 48]
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(t) for t in ticks])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("largest out-of-plane |multiplier| per period")
    ax.set_title("Stability of the planar stroke (1 = neutral)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """python -m mml_sim.studies.floquet_study [--report reproduce/report.md]:
    the out-of-plane Floquet multipliers of the three designs' planar
    stroke."""
    import argparse
    import json
    import os
    from pathlib import Path
    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--frequency", type=float, default=8.0)
    ap.add_argument("--designs", default="table1,multilayer,central_joint")
    ap.add_argument("--report", default=None)
    ap.add_argument("--out", default="reproduce")
    ap.add_argument("--from-json", default=None, metavar="FILE")
    ap.add_argument("--no-sweep", action="store_true",
                    help="only the monodromy at --frequency, not the sweep over frequency")
    add_study_args(ap)
    a = ap.parse_args(argv)
    try:
        check_study_args(a)
        if not 0 < a.frequency <= 1e4:
            raise ValueError(f"--frequency: {a.frequency} is outside (0, 1e4] Hz")
        designs = [d.strip() for d in a.designs.split(",") if d.strip()]
        for d in designs:
            preset(d)
    except (ValueError, KeyError) as exc:
        print(f"floquet_study: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.from_json:
        res = json.loads(Path(a.from_json).read_text())
    else:
        res = {"monodromy": {}, "sweep": {}}
        with study_from_args(a, out=out) as st:
            st.note(tool="floquet_study", argv=list(argv or sys.argv[1:]))
            for d in designs:
                m = multipliers(d, a.frequency, study=st)
                m["direct"] = st.call("floquet.decay", decay_point,
                                      {"name": d, "frequency_hz": float(a.frequency)}
                                      ).outputs["direct"]
                res["monodromy"][d] = m
                print(d, m["largest"], m["direct"], flush=True)
            if not a.no_sweep:
                res["sweep"] = sweep(designs, study=st)
        (out / "floquet.json").write_text(json.dumps(res, indent=1))
    png = out / "floquet.png"
    plot(res, png)
    rel = os.path.relpath(png, Path(a.report).parent) if a.report else str(png)
    sec = report(res, rel)
    if a.report:
        insert_section(Path(a.report), sec, BEGIN, END)
    print(sec)
    return 0


if __name__ == "__main__":
    sys.exit(main())
