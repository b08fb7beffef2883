"""The house's plan, checked: no import cycle anywhere in src/, and each
layer imports only what lies below it (docs/architecture.md of the project:
README, *Layout*).

    contract    mml_msgs_py
    core        mml_sim.model, mml_sim.fields          (no rclpy)
    rig         mml_sim.rig                            (no rclpy)
    studies     mml_sim.studies
    recording   mml_sim.recording
    nodes       mml_sim.swimmer_node
    coils       mml_field_controller

Modules are read as source (ast), not imported: an import inside a
function counts as much as one at the top."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

# layer of a module name (first prefix that matches), and what it may import
LAYERS = [
    ("mml_msgs_py", {"mml_msgs_py"}),
    ("mml_sim.model", {"mml_msgs_py.files", "mml_sim.model", "mml_sim.fields"}),
    ("mml_sim.fields", {"mml_sim.fields"}),
    ("mml_sim.rig", {"mml_msgs_py", "mml_sim.model", "mml_sim.fields", "mml_sim.rig"}),
    ("mml_sim.studies", {"mml_msgs_py", "mml_sim.model", "mml_sim.fields", "mml_sim.studies"}),
    ("mml_sim.recording", {"mml_msgs_py", "mml_sim.recording"}),
    ("mml_sim", {"mml_msgs_py", "mml_sim"}),
    ("mml_field_controller", {"mml_msgs_py", "mml_sim", "mml_field_controller"}),
]
NO_ROS = ("mml_sim.model", "mml_sim.fields", "mml_sim.rig", "mml_sim.studies")


def modules() -> dict[str, Path]:
    out = {}
    for f in SRC.rglob("*.py"):
        rel = f.relative_to(SRC).with_suffix("").parts
        if len(rel) < 2 or "build" in rel or rel[0] != rel[1]:
            continue                          # src/<pkg>/<pkg>/... only
        parts = [p for p in rel[1:] if p != "__init__"]
        out[".".join(parts)] = f
    return out


def imports(name: str, path: Path, known) -> set[str]:
    """The project modules ``name`` imports (resolved to the longest known prefix)."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    got = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            cands = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            cands = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for c in cands:
            while c and c not in known:
                c = c.rpartition(".")[0]
            if c and c != name:
                got.add(c)
                break
    return got


def graph():
    mods = modules()
    return mods, {m: imports(m, f, mods) for m, f in mods.items()}


def test_no_import_cycle():
    _, g = graph()
    # depth-first search for a back edge; report the first cycle found
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(g[v]):
            if state.get(w) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(w):] + [w]))
            if w not in state:
                visit(w)
        stack.pop()
        state[v] = 2
    for v in sorted(g):
        if v not in state:
            visit(v)


def _layer(name: str):
    for prefix, allowed in LAYERS:
        if name == prefix or name.startswith(prefix + "."):
            return prefix, allowed
    raise AssertionError(f"{name}: in no layer")


def test_each_layer_imports_only_what_lies_below():
    _, g = graph()
    bad = []
    for m, deps in sorted(g.items()):
        prefix, allowed = _layer(m)
        for d in deps:
            if not any(d == a or d.startswith(a + ".") for a in allowed):
                bad.append(f"{m} -> {d}")
    assert not bad, bad


def test_the_core_and_the_studies_import_no_ros():
    mods, _ = graph()
    bad = []
    for m, f in mods.items():
        if m.startswith(NO_ROS):
            tree = ast.parse(f.read_text())
            for node in ast.walk(tree):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level \
                    else []
                bad += [f"{m} imports {n}" for n in names if n.split(".")[0] in
                        ("rclpy", "geometry_msgs", "nav_msgs", "std_msgs", "sensor_msgs",
                         "diagnostic_msgs", "trajectory_msgs", "rosgraph_msgs")]
    assert not bad, bad
