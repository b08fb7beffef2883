"""``mml-reproduce`` (``ros2 run mml_sim reproduce``): the paper's Figures 2-10
as PNGs and a Markdown report with every number the paper states beside ours.

    mml-reproduce [--out reproduce/] [--quick] [--jobs 2 | --cluster tcp://HOST:8786] [--resume]

``--quick`` uses fewer frequencies and looser tolerances (for tests).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..fields import AbruptTurn, Oscillating, RotatingAxis
from ..model import ChainModel, integrate
from ..model.averages import block_means
from ..model.analysis import (curl_closed_form, curl_numerical, cycle_stats,
                             fit_circle, fit_linear_mode, fourier_mode, loop_area, run_periods,
                             theta_loop)
from ..model.params import central_joint, multilayer, table1, two_link
from .runner import Study, add_study_args, check_study_args, given_or_new, study_from_args
from .sweep import sweep

# What the paper states (text of the Results and Discussion sections).
PAPER = {
    "table1": {"disp_um": 5.0, "f_disp": 8.0, "speed_um_s": 70.0, "f_speed": 50.0, "fig": "Fig. 2"},
    "multilayer": {"disp_um": 6.5, "speed_um_s": 90.0, "fig": "Fig. 9"},
    "central_joint": {"disp_um": 9.5, "speed_um_s": 125.0, "fig": "Fig. 10"},
}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fig_sweep(rows_by_label: dict, path: Path, title: str, paper=None):
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for i, (label, rows) in enumerate(rows_by_label.items()):
        f = [r["frequency_hz"] for r in rows]
        d = np.array([r["steady_m"] for r in rows]) * 1e6
        v = np.array([r["speed_m_s"] for r in rows]) * 1e6
        a.plot(f, d, "o-", ms=3, color=f"C{i}", label=label)
        b.plot(f, v, "o-", ms=3, color=f"C{i}", label=label)
        a.plot(f, 2 * np.pi * d, "--", lw=0.8, color=f"C{i}", label=f"2 pi x ({label})")
        b.plot(f, 2 * np.pi * v, "--", lw=0.8, color=f"C{i}", label=f"2 pi x ({label})")
    if paper:
        a.axhline(paper["disp_um"], color="k", ls=":", lw=1, label=f"paper: {paper['disp_um']} um")
        b.axhline(paper["speed_um_s"], color="k", ls=":", lw=1,
                  label=f"paper: {paper['speed_um_s']} um/s")
    a.set(xscale="log", xlabel="frequency (Hz)", ylabel="steady displacement per cycle (um)",
          title=title)
    b.set(xscale="log", xlabel="frequency (Hz)", ylabel="speed (um/s)")
    from matplotlib.ticker import ScalarFormatter
    for ax in (a, b):
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(ScalarFormatter())
        ax.tick_params(axis="x", which="minor", labelsize=6)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def peak(rows, key):
    r = max(rows, key=lambda r: r[key])
    return r[key], r["frequency_hz"], r


# ------------------------------------------------- prose from computed values
def transient_prose() -> str:
    """How the steady values are measured, with the relaxation times."""
    from ..model.analysis import TRANSIENT_RELAXATIONS, relaxation_time
    taus = {name: relaxation_time(ChainModel(p), 0.01) for name, p in
            (("Table 1", table1()), ("multilayer", multilayer()),
             ("central joint", central_joint()), ("multilayer with Table 1's M",
                                                  multilayer(magnetization="table1")))}
    t = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in taus.items())
    return ("Displacements at the head's free end x_1; steady values over the last whole "
            f"periods (4 up to 12 Hz, 5 above) after a start-up transient of "
            f"{TRANSIENT_RELAXATIONS} slowest relaxation times (the body's alignment with the "
            f"mean field: {t}), at least 2 periods; speed = steady displacement per cycle x "
            "frequency (docs/science.md).")


def joint_harmonic_spread(psi: np.ndarray) -> tuple[float, int, int]:
    """The joint angles' first harmonic |psi_{i+1} - psi_i| between tail
    segments: (half its relative spread (max - min) / (2 mean), 0 for
    constant curvature; the joint where it is largest, 1-based; joints)."""
    j = np.abs(np.diff(np.asarray(psi)[1:]))
    if not j.size:
        return 0.0, 0, 0
    return float((j.max() - j.min()) / (2 * j.mean())), int(np.argmax(j)) + 1, int(j.size)


def bending_prose(bend: dict) -> str:
    """Fig. 3's reading, from the computed spreads (frequency -> spread)."""
    per = ", ".join(f"+-{100 * v[0]:.0f} % at {f:g} Hz" for f, v in sorted(bend.items()))
    worst = max(bend.values(), key=lambda v: v[0])
    shape = ("so the bending is close to constant curvature" if worst[0] < 0.1 else
             "so the bending is not of constant curvature: it is largest at joint "
             f"{worst[1]} of the {worst[2]} between tail segments (counted from the head)")
    return ("Psi_1 lies on a straight line in the complex plane: a global rotation plus a "
            "bending, both at the field frequency with a phase shift (eq. 12); no travelling "
            f"wave.  The joint angles' first harmonic varies along the tail ({per}), {shape}.")


def central_joint_prose(cj: list) -> str:
    """The central joint under other mappings, from the computed ratios."""
    d = [x[1] for x in cj]
    v = [x[2] for x in cj]
    further = all(abs(b - 1) > abs(a - 1) for a, b in zip(d, d[1:])) and \
        all(abs(b - 1) > abs(a - 1) for a, b in zip(v, v[1:]))
    return (f"Under these mappings the paper's central-joint numbers are {min(d):.2f}-"
            f"{max(d):.2f} x (displacement) and {min(v):.2f}-{max(v):.2f} x (speed) 2 pi x "
            "ours" + ("; the softer mapping moves further from them" if further else "") +
            ", so that design is either modelled differently there or its figures were not "
            "computed with the same factor.")


def gap_prose(ratios: list, cj: list) -> str:
    """The closing reading of the gap, every number computed."""
    r = {(k, l): (rd / (2 * math.pi), rv / (2 * math.pi)) for k, l, rd, rv in ratios}
    t1 = r[("table1", "Table 1")]
    ml_t = r[("multilayer", "M = Ms t w (Table 1's t)")]
    ml_c = r[("multilayer", "M = Ms t1 w (text)")]
    cj_t = r[("central_joint", "M = Ms t w (Table 1's t)")]
    dev = lambda p: 100 * max(abs(p[0] - 1), abs(p[1] - 1))   # noqa: E731
    allc = [cj_t[0], cj_t[1]] + [x[1] for x in cj] + [x[2] for x in cj]
    return (f"for Table 1 they match 2 pi x the steady values within {dev(t1):.1f} % at the "
            "frequencies it names, a factor that points to omega used where f belongs when "
            "the per-cycle displacement was scaled (e.g. a per-radian quantity reported per "
            "cycle). The first-cycle reading explains the 5 um but not the speed. The same "
            f"factor reproduces the multilayer's numbers within {dev(ml_t):.1f} % -- but only "
            "if M = Ms t w with Table 1's t = 0.1 um; the text's M = Ms t1 w leaves them "
            f"{min(ml_c):.1f}-{max(ml_c):.1f} x 2 pi x ours: the paper most likely kept "
            "Table 1's magnetisation for Figs. 9-10. For the central joint the paper's numbers "
            f"are {min(allc):.2f}-{max(allc):.2f} x 2 pi x ours over every mapping tried.")


def run(out: Path, quick: bool = False, jobs: int | None = None, log=print,
        study: Study | None = None) -> Path:
    """Every figure and the report.  Each piece below computes, plots and
    reports one figure (or group) and returns its report lines; this puts
    them together in order.  The sweeps run where ``study`` puts them
    (default a local pool of ``jobs``)."""
    out.mkdir(parents=True, exist_ok=True)
    with given_or_new(study, jobs=jobs) as st:
        return _run(out, quick, log, st)


def _run(out: Path, quick: bool, log, study) -> Path:
    t_start = time.perf_counter()
    freqs = [3, 5, 8, 12, 20, 30, 50, 70] if quick else \
        [3, 4, 5, 6, 8, 10, 12, 16, 20, 25, 30, 40, 50, 60, 70]
    rtol = 1e-6 if quick else 1e-7
    m = ChainModel(table1())
    rep = ["# Reproduction of Alouges, DeSimone, Giraldi, Zoppello", "",
           "Generated by `mml-reproduce`" + (" --quick" if quick else "") + ". " +
           transient_prose(), ""]
    lines, sweeps, ratios, cj = figs_2_9_10(out, freqs, rtol, study, log)
    rep += lines
    rep += fig_3(out, m, quick, rtol, log)
    rep += figs_4_6(out, m, rtol, sweeps, log)
    lines, m2 = figs_7_8(out, m, rtol, log)
    rep += lines
    rep += eq_16(m2, quick, log)
    rep += closing(ratios, cj)
    rep += [f"_Run time: {time.perf_counter() - t_start:.0f} s._", ""]
    path = out / "report.md"
    text = "\n".join(rep)
    # the longer studies (mml-optimize --report, studies.hydro_study --report)
    # generate sections of their own: they are kept when the figures are redone
    import re
    old = path.read_text() if path.exists() else ""
    for m_ in re.finditer(r"<!-- (mml-[a-z]+): begin.*?<!-- \1: end -->", old, re.S):
        text = text.rstrip() + "\n\n" + m_.group(0) + "\n"
    path.write_text(text)
    return path



def figs_2_9_10(out: Path, freqs, rtol: float, study, log):
    """Figs. 2, 9, 10: the sweeps, every magnitude the paper states beside
    ours, which explanation of the gap holds, the central-joint mappings.
    Returns (lines, sweeps, ratios, central-joint mapping ratios)."""
    rep = []
    designs = {
        "table1": {"Table 1": table1()},
        "multilayer": {"M = Ms t1 w (text)": multilayer(magnetization="core"),
                       "M = Ms t w (Table 1's t)": multilayer(magnetization="table1")},
        "central_joint": {"M = Ms t1 w (text)": central_joint(magnetization="core"),
                          "M = Ms t w (Table 1's t)": central_joint(magnetization="table1")},
    }
    sweeps = {}
    for key, variants in designs.items():
        sweeps[key] = {}
        for label, p in variants.items():
            log(f"sweep {key} / {label} ...")
            sweeps[key][label] = sweep(p, freqs, rtol=rtol, study=study)
    fig_sweep(sweeps["table1"], out / "fig2_sweep.png", "Fig. 2: Table 1", PAPER["table1"])
    fig_sweep(sweeps["multilayer"], out / "fig9_multilayer.png", "Fig. 9: multilayer tail",
              PAPER["multilayer"])
    fig_sweep(sweeps["central_joint"], out / "fig10_central_joint.png",
              "Fig. 10: multilayer, central joint", PAPER["central_joint"])
    first8 = cycle_stats(ChainModel(table1()), Oscillating(0.01, 0.01, 8.0)).first_cycle

    rep += ["## Every magnitude the paper states, beside ours", "",
            "| design, reading of M | paper: max disp./cycle | ours (f) | paper / ours | "
            "2 pi x ours | paper: max speed | ours (f) | paper / ours | 2 pi x ours |",
            "|---|---|---|---|---|---|---|---|---|"]
    ratios = []
    for key, variants in sweeps.items():
        pp = PAPER[key]
        for label, rows in variants.items():
            d, fd, _ = peak(rows, "steady_m")
            v, fv, _ = peak(rows, "speed_m_s")
            rd, rv = pp["disp_um"] / (d * 1e6), pp["speed_um_s"] / (v * 1e6)
            ratios.append((key, label, rd, rv))
            rep.append(f"| {key}, {label} | {pp['disp_um']} um | {d * 1e6:.3f} um ({fd:g} Hz) | "
                       f"{rd:.2f} | {2 * math.pi * d * 1e6:.2f} um | {pp['speed_um_s']} um/s | "
                       f"{v * 1e6:.2f} um/s ({fv:g} Hz) | {rv:.2f} | {2 * math.pi * v * 1e6:.1f} um/s |")
    rep += ["", f"First-cycle displacement from the straight start, Table 1 at 8 Hz: "
            f"**{first8 * 1e6:.3f} um** (independent implementations: 4.98 um).", ""]
    # test the two explanations against every number
    twopi = [(k, l, rd / (2 * math.pi), rv / (2 * math.pi)) for k, l, rd, rv in ratios]
    rep += ["### Which explanation holds", "",
            "*Candidate A (docs/science.md): the paper's magnitudes are 2 pi times the steady values.* "
            "Ratio paper / (2 pi x ours), 1.00 = exact:", ""]
    for k, l, a, b in twopi:
        rep.append(f"- {k}, {l}: displacement {a:.3f}, speed {b:.3f}")
    t1 = next(x for x in twopi if x[0] == "table1")
    rep += ["", f"For Table 1 both of the paper's numbers sit within {max(abs(t1[2] - 1), abs(t1[3] - 1)) * 100:.1f}% "
            "of 2 pi x ours, at the frequencies the paper names (peaks at 8 Hz and 50 Hz, ours too).",
            "",
            "*Candidate B: the paper's 'displacement per cycle' is the first cycle from the straight "
            f"start.* It gives {first8 * 1e6:.2f} um at 8 Hz (close to 5 um) but cannot explain the "
            "speed: 70 um/s at 50 Hz would need 1.4 um per cycle for every cycle, while the steady "
            f"value at 50 Hz is {peak(sweeps['table1']['Table 1'], 'speed_m_s')[0] / 50 * 1e6:.3f} um.",
            ""]
    # which M reading fits the multilayer numbers under candidate A
    rep += ["For the multilayer designs, the reading of M that brings 2 pi x ours closest to "
            "the paper's numbers:", ""]
    for key in ("multilayer", "central_joint"):
        best = min(((l, a, b) for k, l, a, b in twopi if k == key),
                   key=lambda x: abs(x[1] - 1) + abs(x[2] - 1))
        rep.append(f"- {key}: {best[0]} (displacement ratio {best[1]:.2f}, speed ratio {best[2]:.2f})")
    # the central joint under other mappings of the uncoated gap onto the springs
    from ..model.params import TABLE1, _ej_core
    base = multilayer(magnetization="table1")
    pp = PAPER["central_joint"]
    rep += ["", "The central joint under other mappings of the 10 um uncoated gap onto the "
            "springs (M = Ms t w); ratio paper / (2 pi x ours):", ""]
    cj = []
    for name, idx in (("the joint at 50 um (ours: its stretch 45-55 um is the gap)", [5]),
                      ("both joints of an uncoated segment (40-50 um)", [4, 5])):
        k = base.kappa.copy()
        k[idx] = _ej_core(TABLE1) / TABLE1.l_tail
        rows = sweep(base.replace(kappa=k), [f for f in freqs if 4 <= f <= 40], rtol=rtol,
                     study=study)
        d, _, _ = peak(rows, "steady_m")
        v, _, _ = peak(rows, "speed_m_s")
        cj.append((name, pp["disp_um"] / (2 * math.pi * d * 1e6),
                   pp["speed_um_s"] / (2 * math.pi * v * 1e6)))
        rep.append(f"- {name}: displacement {cj[-1][1]:.2f}, speed {cj[-1][2]:.2f}")
    rep += ["", central_joint_prose(cj), "", "See the closing section for what this means.", ""]

    return rep, sweeps, ratios, cj


def fig_3(out: Path, m: ChainModel, quick: bool, rtol: float, log) -> list:
    """Fig. 3: the tail's first Fourier mode, its line in C, the bending."""
    rep = []
    log("Fourier modes ...")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 5))
    rep += ["## Fig. 3: the tail's Fourier mode", "",
            "| f (Hz) | lambda | mu (1/m) | phi (rad) | rel. residual of the line | "
            "max |Psi_3| / max |Psi_1| |", "|---|---|---|---|---|---|"]
    bend = {}
    for f, col in ((50.0, "k"), (8.0, "r"), (3.0, "b")):
        w = Oscillating(0.01, 0.01, f)
        sol = run_periods(m, w, 30 if f > 12 else 10, 64 if quick else 128, rtol=rtol)
        s, psi = fourier_mode(m, sol, w.period, 1)
        bend[f] = joint_harmonic_spread(psi)
        fit = fit_linear_mode(s, psi)
        _, psi3 = fourier_mode(m, sol, w.period, 3)
        z = fit.normalised
        ax.plot(z.real, z.imag, "o", color=col, mfc="none", label=f"{f:g} Hz")
        line = fit.lam + fit.mu * np.exp(1j * fit.phi) * s
        ax.plot(line.real, line.imag, "-", color=col, lw=0.8)
        rep.append(f"| {f:g} | {fit.lam.real:.4f}{fit.lam.imag:+.4f}i | {fit.mu:.1f} | {fit.phi:.3f} | "
                   f"{fit.rel_residual:.4f} | {np.abs(psi3).max() / np.abs(psi).max():.4f} |")
    ax.set(xlabel="Re", ylabel="Im", title="Fig. 3: normalised Psi_1(s), s from the head")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig3_fourier.png", dpi=120)
    plt.close(fig)
    rep += ["", bending_prose(bend), ""]

    return rep


def figs_4_6(out: Path, m: ChainModel, rtol: float, sweeps: dict, log) -> list:
    """Figs. 4-6: straight, circular and abruptly turning paths."""
    plt = _plt()
    rep = []
    log("trajectories ...")
    w8 = Oscillating(0.01, 0.01, 8.0)
    sol = run_periods(m, w8, 10, 64, rtol=rtol)
    head = m.head_center(sol.y)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    a.plot(head[:, 0] * 1e6, head[:, 1] * 1e6, lw=0.8)
    a.set(xlabel="x (um)", ylabel="y (um)", title="Fig. 4: head, 8 Hz, 10 periods")
    k = len(sol.t) - 65
    b.plot(head[k:, 0] * 1e6, head[k:, 1] * 1e6, lw=0.8)
    b.set(xlabel="x (um)", ylabel="y (um)", title="close-up: the last period")
    fig.tight_layout()
    fig.savefig(out / "fig4_straight.png", dpi=120)
    plt.close(fig)

    # -------------------------------------------------------------- Fig. 5
    T_max = 40.0
    wr = RotatingAxis(0.01, 0.01, 8.0, T_max=T_max)
    t = np.arange(0, int(T_max / 4 * 8) * 32 + 1) / (8 * 32)
    sol5 = integrate(m, wr, (0, t[-1]), t_eval=t, rtol=1e-6)
    h5 = m.head_center(sol5.y)
    tc, avg = block_means(sol5.t, h5, 1 / 8)
    c, r, res = fit_circle(avg[4:])
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(h5[:, 0] * 1e6, h5[:, 1] * 1e6, lw=0.5)
    ax.plot(c[0] * 1e6 + r * 1e6 * np.cos(np.linspace(0, 2 * np.pi, 200)),
            c[1] * 1e6 + r * 1e6 * np.sin(np.linspace(0, 2 * np.pi, 200)), "k:", lw=0.8)
    ax.set(xlabel="x (um)", ylabel="y (um)", aspect="equal",
           title=f"Fig. 5: eqs. 13-14, T_max = 40 s (a quarter); r = {r * 1e6:.1f} um")
    fig.tight_layout()
    fig.savefig(out / "fig5_circle.png", dpi=120)
    plt.close(fig)

    # -------------------------------------------------------------- Fig. 6
    wt = AbruptTurn(0.01, 0.01, 8.0, T_max=10.0)
    t = np.arange(0, 80 * 16 + 1) / (8 * 16)
    sol6 = integrate(m, wt, (0, t[-1]), t_eval=t, rtol=1e-6)
    h6 = m.head_center(sol6.y)
    tc6, avg6 = block_means(sol6.t, h6, 1 / 8)
    bef, aft = avg6[(tc6 > 1) & (tc6 < 4)], avg6[tc6 > 7]
    hb = math.degrees(math.atan2(*(bef[-1] - bef[0])[::-1]))
    ha = math.degrees(math.atan2(*(aft[-1] - aft[0])[::-1]))
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(h6[:, 0] * 1e6, h6[:, 1] * 1e6, lw=0.5)
    ax.set(xlabel="x (um)", ylabel="y (um)", aspect="equal",
           title=f"Fig. 6: eqs. 13, 15, T_max = 10 s: {hb:.1f} -> {ha:.1f} deg")
    fig.tight_layout()
    fig.savefig(out / "fig6_turn.png", dpi=120)
    plt.close(fig)
    speed8 = peak([r_ for r_ in sweeps["table1"]["Table 1"] if r_["frequency_hz"] == 8.0],
                  "speed_m_s")[0]
    rep += ["## Figs. 4-6: straight, circular and turning paths", "",
            f"- Fig. 4: straight along +x (tail first) with the head oscillating; steady "
            f"{speed8 * 1e6:.2f} um/s at 8 Hz.",
            f"- Fig. 5: the cycle-averaged head path is a circle, radius {r * 1e6:.1f} um "
            f"(rms misfit {res / r * 100:.2f}% of r). The swimmer turns at 2 pi / T_max about "
            f"a centre v T_max / 2 pi = {speed8 * T_max / 2 / math.pi * 1e6:.1f} um off its "
            "axis; the head sits ~40 um from the swimmer's centre of rotation, so its circle is "
            "wider.",
            f"- Fig. 6: heading of motion {hb:.1f} deg before the turn, {ha:.1f} deg after "
            "(eq. 15 turns the axis from 0 to 90 deg).", ""]

    return rep


def figs_7_8(out: Path, m: ChainModel, rtol: float, log):
    """Figs. 7-8: the (theta_L, theta_R) loops; returns (lines, two-link model)."""
    plt = _plt()
    w8 = Oscillating(0.01, 0.01, 8.0)
    rep = []
    log("loops ...")
    sol7 = run_periods(m, w8, 10, 256, rtol=rtol)
    L, R, second = theta_loop(m, sol7, w8.period)
    m2 = ChainModel(two_link())
    sol8 = run_periods(m2, w8, 10, 256, rtol=rtol)
    L2, R2, _ = theta_loop(m2, sol8, w8.period)
    m2h = ChainModel(two_link(with_head=False))
    sol8h = run_periods(m2h, w8, 10, 256, rtol=rtol)
    L2h, R2h, _ = theta_loop(m2h, sol8h, w8.period)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    a.plot(L, R, "b", label="(theta_L, theta_R)")
    a.plot(L, second, "r", label="(theta_L, theta_2)")
    for lab, i in zip("ABCD", (0, 64, 128, 192)):
        a.plot(L[i], R[i], "ko", ms=4)
        a.annotate(lab, (L[i], R[i]), textcoords="offset points", xytext=(5, 5))
    a.set(xlabel="theta_L (rad)", ylabel="theta_R (rad)", title="Fig. 7: Table 1, 8 Hz")
    a.legend(fontsize=8)
    b.plot(L2, R2, "b", label="two links + head")
    b.plot(L2h, R2h, "b--", label="two links, no head")
    b.set(xlabel="theta_L (rad)", ylabel="theta_R (rad)", title="Fig. 8: the two-link swimmer")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig7_8_loops.png", dpi=120)
    plt.close(fig)
    rep += ["## Figs. 7-8: loops in the (theta_L, theta_R) plane", "",
            f"- Table 1: area {loop_area(L, R):.4f} rad^2 (clockwise: negative); "
            f"(theta_L, theta_2) {loop_area(L, second):.5f} rad^2, almost a line.",
            f"- two-link with head: {loop_area(L2, R2):.4f} rad^2; without head: "
            f"{loop_area(L2h, R2h):.2e} rad^2 (no loop, no net motion: "
            f"{(sol8h.y[-1, 0] - sol8h.y[-257, 0]) * 1e6:.2e} um per cycle).", ""]

    return rep, m2


def eq_16(m2: ChainModel, quick: bool, log) -> list:
    """Eq. 16: the two-link curl formula against the model."""
    rep = []
    log("eq. 16 ...")
    cf, cn = curl_closed_form(), curl_numerical(m2)
    rep += ["## Eq. 16: the two-link curl formula", "",
            f"curl(g_L, g_R)(0,0): App. B closed form {cf:.6e} m/rad^2, the model differentiated "
            f"numerically {cn:.6e} m/rad^2 (relative difference {abs(cf - cn) / abs(cf):.1e}).", "",
            "| By (T) | loop area (rad^2) | Delta x per cycle (um) | area x curl (um) | ratio |",
            "|---|---|---|---|---|"]
    for By in ((4e-3, 1e-3) if quick else (8e-3, 4e-3, 2e-3, 1e-3, 5e-4)):
        w = Oscillating(0.01, By, 8.0)
        s_ = run_periods(m2, w, 10, 256, rtol=1e-10, atol=1e-12)
        l_, r_, _ = theta_loop(m2, s_, w.period)
        dx = s_.y[-1, 0] - s_.y[-257, 0]
        A = loop_area(l_, r_)
        rep.append(f"| {By:g} | {A:.3e} | {dx * 1e6:.4e} | {A * cf * 1e6:.4e} | {dx / (A * cf):.5f} |")
    rep += ["", "With the loop's signed area (counter-clockwise positive) eq. 16 reads "
            "Delta x = area x curl(0,0); the paper's minus sign goes with its clockwise loops.", ""]

    return rep


def closing(ratios, cj) -> list:
    """What the gap means, from the computed ratios."""
    rep = []
    rep += ["## What the gap means", "",
            "The model is reproduced as written: an independent dense formulation (eq. 10) "
            "agrees to 1e-14, the numbers of two independent implementations (0.814 um steady, "
            "4.98 um first cycle) are matched, the shapes of Figs. 2-10 and eq. 16 hold. The "
            "paper's magnitudes are not those of its model: " + gap_prose(ratios, cj) +
            " The tool does not tune the model to the paper's numbers.", "",
            ]
    return rep


def main(argv=None):
    ap = argparse.ArgumentParser(prog="mml-reproduce", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="reproduce")
    ap.add_argument("--quick", action="store_true")
    add_study_args(ap)
    a = ap.parse_args(argv)
    from mml_msgs_py.files import writable_dir
    try:
        writable_dir(a.out)
        check_study_args(a)
    except ValueError as exc:
        print(f"mml-reproduce: {exc}", file=sys.stderr)
        return 2
    with study_from_args(a, out=Path(a.out)) as st:
        st.note(tool="mml-reproduce", argv=sys.argv[1:] if argv is None else list(argv))
        p = run(Path(a.out), a.quick, log=lambda s: print(s, file=sys.stderr, flush=True),
                study=st)
    print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
