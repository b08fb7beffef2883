"""The hydrodynamics study (beyond the paper): the paper's three designs
under RFT, local hydrodynamics and full regularised-Stokeslet interactions
(:mod:`mml_sim.model.hydro`), and the report section it writes."""

from __future__ import annotations

import numpy as np

from ..fields import Oscillating
from ..model.chain import ChainModel
from ..model.hydro import StokesletSwimmer, steady_drift
from ..model.params import central_joint, multilayer, preset, table1
from .report import insert_section


def compare(frequency_hz: float = 8.0, designs=None, **kw) -> dict:
    """Steady displacement per cycle of the paper's designs: RFT (the
    paper), local hydrodynamics and full hydrodynamic interactions."""
    designs = designs or {"table1": table1(), "multilayer": multilayer(),
                          "central_joint": central_joint()}
    w = Oscillating(0.01, 0.01, frequency_hz)
    out = {}
    for name, p in designs.items():
        rft = steady_drift(ChainModel(p), w)
        loc = steady_drift(StokesletSwimmer(p, local=True, **kw), w)
        full_sw = StokesletSwimmer(p, **kw)
        full = steady_drift(full_sw, w)
        out[name] = {"rft_m": rft, "local_m": loc, "full_m": full, "mu_pa_s": full_sw.mu,
                     "head_radius_m": getattr(full_sw, "head_radius", None),
                     "points": len(full_sw.seg)}
    return out


BEGIN = "<!-- mml-hydro: begin (generated; do not edit) -->"
END = "<!-- mml-hydro: end -->"


def report(res: dict, frequency_hz: float, out_png, rel: str) -> str:
    """The report's section on RFT against hydrodynamics, from the values."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(res)
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    x = np.arange(len(names))
    for k, (key, label) in enumerate((("rft_m", "RFT (the paper)"),
                                      ("local_m", "local hydrodynamics"),
                                      ("full_m", "full interactions"))):
        ax.bar(x + (k - 1) * 0.27, [res[n][key] * 1e6 for n in names], 0.27, label=label)
    ax.set_xticks(x, names)
    ax.set(ylabel="steady displacement per cycle (um)",
           title=f"RFT against regularised Stokeslets, {frequency_hz:g} Hz")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    r0 = next(iter(res.values()))
    rank = lambda key: sorted(names, key=lambda n: -res[n][key])   # noqa: E731
    lines = [BEGIN, "", "## Beyond RFT: hydrodynamic interactions", "",
             f"`python -m mml_sim.studies.hydro_study`: each design as {r0['points']} regularised "
             "Stokeslets (Cortez, Fauci & Medovikov 2005; the tail's centre lines and the head "
             f"as a sphere), mu = {r0['mu_pa_s'] * 1e3:.2f} mPa s so that one isolated 10 um "
             "segment has the paper's zeta_perp, the head a sphere of radius "
             f"{r0['head_radius_m'] * 1e6:.1f} um with the paper's head drag.  'Local' drops "
             "the coupling between the pieces: it shows what the segments' own coefficients "
             "do (an isolated short segment has zeta_perp / zeta_par ~ 1.5, not the paper's 2); "
             "'full' adds every interaction.", "",
             "| design | RFT (um/cycle) | local | full | full / RFT |", "|---|---|---|---|---|"]
    for n in names:
        r = res[n]
        lines.append(f"| {n} | {r['rft_m'] * 1e6:.3f} | {r['local_m'] * 1e6:.3f} | "
                     f"{r['full_m'] * 1e6:.3f} | {r['full_m'] / r['rft_m']:.2f} |")
    same = rank("rft_m") == rank("full_m")
    lines += ["", f"Ranking under RFT: {', '.join(rank('rft_m'))}; with the interactions: "
              f"{', '.join(rank('full_m'))} -- " + ("the same." if same else
              "it changes.") + "  The interactions give back much of what the segments' "
              "smaller anisotropy takes (a whole tail is a longer, more anisotropic rod than "
              "one segment).  Cost: dense O(M^3) per evaluation, "
              f"{np.mean([res[n]['wall_s'] for n in names]) / 2 / 6:.0f} s per simulated period "
              f"with M = {r0['points']} points (RFT: ~3 ms).", "",
              f"![RFT against hydrodynamics]({rel})", "", END]
    return "\n".join(lines)


def main(argv=None) -> int:
    """python -m mml_sim.studies.hydro_study [--report reproduce/report.md]: the
    three designs under RFT, local and full hydrodynamics at 8 Hz."""
    import argparse
    import json
    import os
    import time
    from pathlib import Path
    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument("--frequency", type=float, default=8.0)
    ap.add_argument("--report", default=None)
    ap.add_argument("--out", default="reproduce")
    a = ap.parse_args(argv)
    res = {}
    for name in ("table1", "multilayer", "central_joint"):
        t0 = time.time()
        res.update(compare(a.frequency, {name: preset(name)}))
        res[name]["wall_s"] = time.time() - t0
        print(name, json.dumps(res[name]), flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / "hydro_vs_rft.png"
    report_path = Path(a.report) if a.report else None
    rel = os.path.relpath(png, report_path.parent) if report_path else str(png)
    sec = report(res, a.frequency, png, rel)
    (out / "hydro.json").write_text(json.dumps(res, indent=1))
    if report_path is not None:
        insert_section(report_path, sec, BEGIN, END)
    print(sec)
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
