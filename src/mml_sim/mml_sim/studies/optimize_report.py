"""mml-optimize's outputs: plots, the Markdown table and the report
section it writes into reproduce/report.md."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np



def _medium_sentence(h: dict) -> str:
    """The space's further medium (Space.hydro), said in the report."""
    if h.get("hydro") == "stokeslet":
        return (".  Every design, the paper's too, swims with the hydrodynamic interactions "
                f"(regularised Stokeslets, {h.get('points_per_segment', 8)} per tail segment, "
                f"{h.get('head_points', 96)} on the head: `model.hydro`)")
    if h.get("side_wall_y_m") is not None:
        return (f".  Every design, the paper's too, swims along a channel side, the line "
                f"y = {h['side_wall_y_m'] * 1e6:g} um (`forces.SideWall`)")
    return ""

def plots(out: Path, result: dict, curves: dict, evaluations=None) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    files = []

    def save(fig, name: str) -> str:
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        return name

    opt = result["optimum"]["design"]
    t = np.array(opt["permalloy_thickness_m"]) * 1e9
    n = t.size
    L = opt["tail_length_m"] * 1e6
    s = (np.arange(n) + 0.5) * L / n
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    ax.step(np.r_[0, s + L / n / 2], np.r_[t[0], t], where="pre", color="C0",
            label="Permalloy (optimum)")
    ax.axhline(100, color="C1", ls="--", lw=1, label="Table 1: 100 nm Permalloy")
    ax.axhline(50, color="C2", ls=":", lw=1, label="multilayer core: 50 nm")
    c = opt["al_coating_m"] * 1e9
    if c > 0:
        ax.fill_between(np.r_[0, s + L / n / 2], 0, 2 * c, step="pre", color="0.85",
                        label=f"Al coating, 2 x {c:.0f} nm", zorder=0)
    for j in opt["uncoated_joints"]:
        ax.axvline(j * L / n, color="C3", lw=1)
    ax.set(xlabel="arc length along the tail (um)", ylabel="thickness (nm)",
           title="the optimum's layers (red: uncoated joints)", ylim=(0, 110))
    ax.legend(fontsize=7, loc="lower left")
    files.append(save(fig, "thickness_profile.png"))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, (label, rows) in enumerate(curves.items()):
        f = [r["frequency_hz"] for r in rows]
        v = [r["speed_m_s"] * 1e6 for r in rows]
        ax.plot(f, v, "o-", ms=3, color=f"C{i}", label=label)
    ax.set(xscale="log", xlabel="frequency (Hz)", ylabel="steady speed (um/s)",
           title="speed against frequency (eq. 11 at the optimum's field)")
    ax.legend(fontsize=8)
    files.append(save(fig, "speed_vs_frequency.png"))
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    if evaluations:
        # from the study's store: the best so far against the evaluations,
        # in the order they finished (failed ones count, as infeasible)
        h = -np.minimum.accumulate(np.asarray(evaluations, dtype=float))
        ax.plot(np.arange(1, h.size + 1), h, "-", color="C0",
                label="differential evolution (study store)")
        xlabel = "evaluation"
    else:
        h = -np.array(result["search"]["history"])
        ax.plot(np.arange(1, h.size + 1), h, "-", color="C0", label="differential evolution")
        xlabel = "generation"
    ax.axhline(result["optimum"]["value"], color="C3", ls="--", lw=1, label="after the local stage (SLSQP)")
    best_paper = max(r["value"] for r in result["paper"].values())
    ax.axhline(best_paper, color="k", ls=":", lw=1, label="best paper design")
    ax.set(xlabel=xlabel, ylabel=f"best {result['space']['objective']}",
           title="convergence")
    ax.legend(fontsize=8)
    files.append(save(fig, "convergence.png"))
    return files


def table_md(result: dict) -> str:
    rows = ["| design | speed (um/s) | displacement per cycle (um) | best frequency (Hz) | "
            "largest joint angle (rad) | gain |", "|---|---|---|---|---|---|"]
    ref = max(r["value"] for r in result["paper"].values())
    for name, r in list(result["paper"].items()) + [("optimum", result["optimum"])]:
        rows.append(f"| {name} | {r['speed_m_s'] * 1e6:.2f} | {abs(r['steady_m']) * 1e6:.3f} | "
                    f"{r['frequency_hz']:.2f} | {r['max_joint_rad']:.3f} | "
                    f"x{r['value'] / ref:.2f} |")
    return "\n".join(rows)


FREE_NAMES = {"frequency_hz": "the driving frequency", "ratio_rad": "the field ratio By/Bx",
              "n_segments": "the number of segments", "tail_length_m": "the tail length"}
BEGIN = "<!-- mml-optimize: begin (generated; do not edit) -->"
END = "<!-- mml-optimize: end -->"


def search_lines(result: dict) -> list[str]:
    """The search from each seed, the KKT check and the seeds' agreement."""
    srch = result["search"]
    rows = ["The search from each seed: differential evolution on the penalised "
            "objective, then SLSQP with the constraints explicit (the discrete "
            "variables held), then a first-order check: at a constrained optimum "
            "the speed's gradient is a non-negative combination of the active "
            "constraints' gradients (the stationarity residual is what is left; "
            f"tolerance {srch['seeds'][0]['kkt']['tolerance'] if srch['seeds'][0]['kkt'] else '-'}"
            ").", "",
            "| seed | global stage (um/s) | after SLSQP | below the best | KKT residual at "
            "the global point | after SLSQP | active constraints (multiplier) |",
            "|---|---|---|---|---|---|---|"]
    for r in srch["seeds"]:
        k, k0 = r["kkt"], r["global_point_kkt"]
        act = ", ".join(f"{n} ({v:.3g})" for n, v in k["active"].items() if v > 0) \
            if k else "-"
        rows.append(f"| {r['seed']} | {r['value_global']:.3f} | {r['value']:.3f} | "
                    f"{100 * r['shortfall']:.2f} % | "
                    f"{k0['stationarity']:.2g} {'(infeasible)' if k0 and not k0['feasible'] else ''}"
                    f" | {k['stationarity']:.2g} {'KKT' if k['ok'] else 'not KKT'} | {act} |"
                    if k and k0 else f"| {r['seed']} | {r['value_global']:.3f} | - | - | - | - | - |")
    within = srch["within_tolerance"]
    rows += ["", (f"Every seed ends within {100 * srch['spread_tolerance']:.1f} % of the best "
                  f"(the furthest {100 * srch['spread']:.2f} %)." if within else
                  "Not every seed ends within "
                  f"{100 * srch['spread_tolerance']:.1f} % of the best: "
                  + "; ".join(srch["apart"]) + "."), ""]
    return rows


def report_section(result: dict, rel: str) -> str:
    """The report's section, from the computed values only."""
    sp = result["space"]
    opt = result["optimum"]
    d = opt["design"]
    bestp = max(result["paper"].items(), key=lambda kv: kv[1]["value"])
    gain = opt["value"] / bestp[1]["value"]
    t = np.array(d["permalloy_thickness_m"]) * 1e9
    wf = result.get("waveform")
    lines = [BEGIN, "", "## Can multilayers propel sperm-like swimmers? The optimum", "",
             f"`mml-optimize --seeds {','.join(str(v) for v in result['seeds'])} --budget "
             f"{result['budget']} --local-budget {result['local_budget']}` searched "
             f"{result['search']['nfev']} designs in "
             f"{result['search']['wall_s'] / 60:.1f} min on {result['jobs']} cores "
             f"(one evaluation of Table 1's tail: {result['evaluation_s']['median'] * 1e3:.0f} "
             f"ms; over the search, {result['evaluation_s']['search_mean'] * 1e3:.0f} ms of a "
             f"core on average).  Variables: the Permalloy "
             f"thickness along the tail ({sp['profile_points']} control points, 0 to "
             f"{sp['t_max_m'] * 1e9:.0f} nm), an Al coating on both faces (none, or "
             f"{sp['coat_min_m'] * 1e9:.0f} to {sp['coat_max_m'] * 1e9:.0f} nm: a thinner "
             "film is mostly native oxide), up to "
             f"{sp['max_uncoated']} uncoated joints"
             + "".join(f", {FREE_NAMES[n]}" for n in result["free"])
             + (f".  Every design, the paper's too, swims {sp['wall_height_m'] * 1e6:g} um "
                "above a no-slip wall parallel to its plane (the coverslip: "
                "`model.walls.near_wall`; best.json is the design itself, in free space)"
                if sp.get("wall_height_m") else "")
             + _medium_sentence(sp.get("hydro") or {}) +
             f".  Constraints: the head of Table 1, |B| <= {sp['b_limit_t'] * 1e3:.1f} mT (the "
             f"paper's field at its peak), every segment at least "
             f"{sp['min_thickness_m'] * 1e9:.0f} nm thick, joint angles <= "
             f"{sp['max_joint_rad']} rad over the cycle, the slowest relaxation <= "
             f"{sp['max_relaxation_s']} s.", "",
             table_md(result), "",
             f"The optimum is **{gain:.2f}x** the best of the paper's designs under the same "
             f"constraints and field ({bestp[0]}, {bestp[1]['speed_m_s'] * 1e6:.2f} um/s at "
             f"{bestp[1]['frequency_hz']:.1f} Hz): {opt['speed_m_s'] * 1e6:.2f} um/s at "
             f"{opt['frequency_hz']:.1f} Hz with "
             f"{'By/Bx = %.2f' % (d['by_t'] / d['bx_t'])}.  Its tail: "
             f"{d['n_tail_segments']} segments over {d['tail_length_m'] * 1e6:.0f} um, Permalloy "
             f"from {t.min():.0f} to {t.max():.0f} nm (head end {t[0]:.0f} nm, free end "
             f"{t[-1]:.0f} nm), "
             + (f"Al coating {d['al_coating_m'] * 1e9:.1f} nm, uncoated joints "
                f"{d['uncoated_joints'] or 'none'}" if d['al_coating_m'] > 0 else
                "no Al coating") + "; largest joint angle "
             f"{opt['max_joint_rad']:.3f} rad.  Re-evaluated from `best.json` by `mml-sweep` in "
             f"a separate process (rtol 1e-7): {result['reevaluated']['speed_m_s'] * 1e6:.3f} "
             f"um/s, {100 * result['reevaluated']['relative_difference']:+.3f} % from the "
             "optimiser's value.", "",
             *search_lines(result),
             f"![thickness profile]({rel}/thickness_profile.png)", "",
             f"![speed against frequency]({rel}/speed_vs_frequency.png)", "",
             f"![convergence]({rel}/convergence.png)", "",
             "Sensitivity: the speed when each quantity of the optimum is 10 % off, as a "
             "fabrication error would make it (°: outside the design's bounds -- thinner "
             "than the handling minimum or thicker than t_max -- computed all the same):", "",
             "| quantity | -10 % | +10 % |", "|---|---|---|"]
    for r in result["sensitivity"]:
        def fmt(key):
            return f"{100 * r[key]:+.1f} %" + (" °" if r.get(key + "_outside") else "")
        lines.append(f"| {r['variable']} | {fmt('minus_10pct')} | {fmt('plus_10pct')} |")
    if wf:
        lines += ["", f"Beyond eq. 11: for the optimum at {wf['frequency_hz']:.1f} Hz, a field of "
                  f"constant magnitude {wf['b_t'] * 1e3:.1f} mT whose direction swings as "
                  f"{wf['harmonics']} harmonics (optimised, {wf['nfev']} evaluations) gives "
                  f"{wf['speed_m_s'] * 1e6:.2f} um/s against {wf['eq11_speed_m_s'] * 1e6:.2f} "
                  f"um/s for eq. 11 at the same peak |B| (x{wf['gain']:.2f}), swimming "
                  f"{math.degrees(wf['direction_rad']):.1f} deg from x; the swing stays within "
                  f"{math.degrees(wf['max_swing_rad']):.0f} deg (bound 90), the largest joint "
                  f"angle {wf['max_joint_rad']:.3f} rad.  Coefficients (rad): sin "
                  f"{[round(v, 3) for v in wf['sin_coeffs_rad']]}, cos "
                  f"{[round(v, 3) for v in wf['cos_coeffs_rad']]}."]
        if wf.get("baselines"):
            best = max(wf["baselines"], key=lambda r: r["speed_m_s"])
            lines += ["", "The plain sinusoidal swings phi = A sin(w t) of the same field, "
                      "where the search starts: " + ", ".join(
                          f"{r['swing_deg']} deg {r['speed_m_s'] * 1e6:.2f} um/s"
                          for r in wf["baselines"]) + ".  " + (
                          f"The search beats the best of them ({best['swing_deg']} deg) by "
                          f"{(wf['speed_m_s'] / best['speed_m_s'] - 1):.1%}."
                          if wf["speed_m_s"] > best["speed_m_s"] * (1 + 1e-6) else
                          f"The search found nothing faster than the {best['swing_deg']} deg "
                          "swing, which is reported.")]
    lines += ["", END]
    return "\n".join(lines)
