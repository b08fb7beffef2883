"""``mml-study`` (``ros2 run mml_sim study``): what a study's store holds,
while it runs or after.

    mml-study info DIR [--json]

Progress (evaluations done, of those planned when the tool said), by kind
and status, the failures with their reasons, the workers, the code
versions, and the best so far (for the optimiser: the lowest objective and
its inputs).  Reads DIR/study.sqlite (:mod:`mml_sim.studies.store`) without
disturbing a study that is writing it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from .store import Store


def info(folder) -> dict:
    with Store(folder, create=False) as st:
        meta = st.meta()
        recs = st.records()
        counts = st.counts()
    out = {"store": str(st.path), "meta": meta, "evaluations": len(recs), "by_kind": counts,
           "failures": [{"kind": r.kind, "status": r.status, "error": r.error,
                         "inputs": r.inputs} for r in recs if not r.ok][:20],
           "workers": sorted({r.worker for r in recs if r.worker}),
           "code_versions": sorted({r.code_version for r in recs}),
           "worker_s": sum(r.wall_s for r in recs if not math.isnan(r.wall_s))}
    planned = meta.get("planned")
    if isinstance(planned, dict):
        out["planned"] = planned
    # the tool names where its objective is: [kind, field of the outputs or
    # null for the outputs themselves], lowest best
    cands = []
    for kind, fld in meta.get("best") or []:
        for r in recs:
            if r.kind == kind and r.ok:
                v = r.outputs if fld is None else r.outputs[fld]
                cands.append((float(v), r))
    if cands:
        v, r = min(cands, key=lambda p: p[0])
        out["best"] = {"kind": r.kind, "value": v, "inputs": r.inputs, "seq": r.seq}
    return out


def text(d: dict) -> str:
    m = d["meta"]
    lines = [f"{d['store']}: {m.get('tool', 'a study')}" +
             (f" ({' '.join(m['argv'])})" if m.get("argv") else "")]
    done = d["evaluations"]
    lines.append(f"evaluations: {done}; {d['worker_s']:.1f} s on workers")
    planned = d.get("planned") or {}
    for kind in sorted(set(d["by_kind"]) | set(planned)):
        by = d["by_kind"].get(kind, {})
        lines.append(f"  {kind}: " + (", ".join(f"{n} {s}" for s, n in sorted(by.items()))
                                      or "none yet") +
                     (f" (of {planned[kind]} planned)" if kind in planned else ""))
    for f in d["failures"]:
        lines.append(f"  {f['status']}: {f['kind']}: {f['error']}")
    lines.append(f"workers: {len(d['workers'])}" +
                 (f" ({', '.join(d['workers'][:6])}{', ...' if len(d['workers']) > 6 else ''})"
                  if d["workers"] else ""))
    lines.append("code: " + ", ".join(d["code_versions"]))
    if "best" in d:
        b = d["best"]
        label = m.get("best_label", "value")
        lines.append(f"best so far: {label} {b['value']:.6g} ({b['kind']}, evaluation "
                     f"{b['seq']})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="mml-study", description="a study's store")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("info", help="progress, failures and the best so far")
    p.add_argument("dir")
    p.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        d = info(a.dir)
    except (FileNotFoundError, OSError) as exc:
        print(f"mml-study: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - sqlite3.DatabaseError: not a store
        print(f"mml-study: {a.dir}: not a study store ({exc})", file=sys.stderr)
        return 2
    print(json.dumps(d, indent=1) if a.json else text(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
