"""Train the example law of the learning environment with CMA-ES: a linear
law (policy.linear_action: tanh of weights . features, 13 weights) that
drives the swimmer round the square, learned from nothing (all weights 0)
without a deep-learning stack.

    python tools/train_cma.py [--generations 20] [--random-paths 0] [--jobs 2]
        [--cluster tcp://HOST:8786 | local:N] [--out DIR [--resume]]
        [--write]

Each evaluation is one episode (learning.linear_episode, a study task: on
the process pool or a Dask cluster like every study); the fitness is the
mean return over the square and ``--random-paths`` random paths (seeds
1..K).  It prints the learning curve (best and mean return per
generation); ``--write`` writes the best weights and that curve into
src/mml_field_controller/mml_field_controller/learned_square.py, the
module ``law:=python:mml_field_controller.learned_square.policy`` loads.
Deterministic for a seed on one process (CMA-ES draws from its own seed;
each episode is deterministic).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mml_field_controller.learning import linear_episode
from mml_field_controller.policy import N_LINEAR
from mml_sim.studies.runner import add_study_args, check_study_args, study_from_args

OUT = Path(__file__).resolve().parents[1] / "src/mml_field_controller/mml_field_controller" \
    / "learned_square.py"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--sigma", type=float, default=0.3, help="CMA-ES's first step size")
    ap.add_argument("--seed", type=int, default=1, help="CMA-ES's seed")
    ap.add_argument("--random-paths", type=int, default=0,
                    help="episodes on random paths (seeds 1..K) besides the square")
    ap.add_argument("--max-time", type=float, default=120.0, help="episode cut-off (s)")
    ap.add_argument("--write", action="store_true",
                    help="write the best weights into learned_square.py")
    add_study_args(ap, out=True)
    a = ap.parse_args(argv)
    check_study_args(a)
    import cma

    episodes = [("square", 0)] + [("random", k) for k in range(1, a.random_paths + 1)]

    def inputs(w):
        return [{"weights": [float(v) for v in w], "path": p, "seed": s,
                 "max_time_s": a.max_time} for p, s in episodes]

    curve, best = [], (-np.inf, None, None)
    t0 = time.perf_counter()
    with study_from_args(a, out=a.out) as st:
        st.note(tool="train_cma", argv=sys.argv[1:])

        def evaluate(pop):
            calls = [d for w in pop for d in inputs(w)]
            recs = st.map("linear_episode", linear_episode, calls, bar=False)
            out = []
            for i in range(len(pop)):
                rs = recs[i * len(episodes):(i + 1) * len(episodes)]
                if not all(r.ok for r in rs):
                    bad = next(r for r in rs if not r.ok)
                    raise SystemExit(f"an episode failed: {bad.status} {bad.error}")
                out.append([r.outputs for r in rs])
            return out

        zero = np.zeros(N_LINEAR)
        first = evaluate([zero])[0]
        before = float(np.mean([e["return"] for e in first]))
        print(f"before (all weights 0): return {before:.1f}, reached "
              f"{sum(e['reached'] for e in first)}/{sum(e['waypoints'] for e in first)}")
        # (elitist: the best law so far stays in the population -- an episode's
        # return is a rugged function of the weights, and without it the search
        # wandered off the first laws that completed the square)
        es = cma.CMAEvolutionStrategy(zero, a.sigma, {"popsize": a.popsize, "seed": a.seed,
                                                      "CMA_elitist": True, "verbose": -9})
        for g in range(a.generations):
            pop = es.ask()
            res = evaluate(pop)
            rets = [float(np.mean([e["return"] for e in r])) for r in res]
            es.tell(pop, [-x for x in rets])
            i = int(np.argmax(rets))
            done = sum(all(e["completed"] for e in r) for r in res)
            if rets[i] > best[0]:
                best = (rets[i], np.array(pop[i]), res[i])
            curve.append((g + 1, rets[i], float(np.mean(rets)), done))
            print(f"generation {g + 1:3d}: best {rets[i]:8.1f}  mean {np.mean(rets):8.1f}  "
                  f"completed {done}/{len(pop)}  ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
    ret, w, eps = best
    print(f"after: best return {ret:.1f} (before {before:.1f}); per episode: "
          + ", ".join(f"{p}#{s}: {e['return']:.1f}, {e['reached']}/{e['waypoints']} in "
                      f"{e['t_s']:.1f} s" for (p, s), e in zip(episodes, eps)))
    print("weights:", json.dumps([round(float(v), 6) for v in w]))
    if a.write:
        write_module(w, before, curve, eps, episodes, a)
        print(f"wrote {OUT}")
    return 0


def write_module(w, before, curve, eps, episodes, a) -> None:
    rows = "\n".join(f"#   {g:3d}  {b:9.1f}  {m:9.1f}  {d:3d}/{a.popsize}" for g, b, m, d in curve)
    eps_txt = "\n".join(f"#   {p} #{s}: return {e['return']:.1f}, reached {e['reached']}/"
                        f"{e['waypoints']} in {e['t_s']:.1f} s"
                        for (p, s), e in zip(episodes, eps))
    text = f'''"""The learning environment's example law, trained by tools/train_cma.py
(CMA-ES on a linear law, policy.linear_action) from all weights 0: it
completes the square.  Load it in the rig with
``law:=python:mml_field_controller.learned_square.policy``.

Generated: do not edit by hand (python tools/train_cma.py --write).
"""

# training: {" ".join(sys.argv[1:])}
# return before (weights 0): {before:.1f}
# generation, best return, mean return, completed/population:
{rows}
# the best law's episodes:
{eps_txt}

from .policy import linear_action

WEIGHTS = {json.dumps([round(float(v), 6) for v in w])}


def policy(obs) -> float:
    """The trained law: an action in [-1, 1] for policy.LawView's observation."""
    return linear_action(WEIGHTS, obs)
'''
    OUT.write_text(text)


if __name__ == "__main__":
    sys.exit(main())
