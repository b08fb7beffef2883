"""Decode a recording with Foxglove's own ROS 2 stack (@foxglove/rosmsg's
parser and @foxglove/rosmsg2-serialization's CDR reader, from npm, pinned
in tools/foxglove_check/package-lock.json and installed by setup)."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
from pathlib import Path

from mml_sim.recording import bagfile as mcap_io

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "foxglove_check" / "decode.js"


def foxglove_decode(path) -> tuple[dict, list]:
    """({type: "ok" or the parser's error}, [(topic, ok, value or error)])
    for every message of every channel of ``path``, in file order."""
    node = shutil.which("node")
    assert node, "Node.js is needed to run Foxglove's decoder (see scripts/setup.sh)"
    assert (SCRIPT.parent / "node_modules" / "@foxglove" / "rosmsg").is_dir(), \
        "Foxglove's packages are missing: run scripts/setup.sh (npm ci)"
    schemas, msgs, topics = {}, [], []
    for sch, ch, m in mcap_io.iter_messages(path):
        schemas[sch.name] = sch.data.decode()
        msgs.append({"type": sch.name, "data": base64.b64encode(m.data).decode()})
        topics.append(ch.topic)
    r = subprocess.run([node, str(SCRIPT)], input=json.dumps({"schemas": schemas,
                                                              "messages": msgs}),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    return out["schemas"], [(t, d["ok"], d.get("value", d.get("error")))
                            for t, d in zip(topics, out["messages"])]


def leaves(value, prefix: str = "") -> dict:
    """Numeric leaves of a decoded message as {'a.b[i].c': number}."""
    out = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(leaves(v, f"{prefix}{k}."))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.update(leaves(v, f"{prefix[:-1]}[{i}]."))
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out[prefix[:-1]] = value
    return out
