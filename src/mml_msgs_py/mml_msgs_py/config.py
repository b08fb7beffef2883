"""One configuration per node (pure Python, no ROS): a frozen dataclass whose
fields carry their default, description, range or choices and checks
(:func:`param`).  From it come the node's declared parameters
(:mod:`.node_utils`), its ``--help`` (:func:`usage`), the settings the
offline loop runs with (the same dataclass, built with :func:`build`) and
the parameter tables of docs/interfaces.md (:func:`docs_table`), so none of
them can drift from another.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Spec:
    """A parameter: default, description, optional range / choices / check."""

    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = None   # returns a reason or None
    dynamic: bool = False          # any type is taken (the check decides), e.g. [] for a list

    def reason(self, v) -> str | None:
        """Why ``v`` is not a valid value (None: it is)."""
        if isinstance(self.default, float):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f"expected a number, got {v!r}"
            if not math.isfinite(v):
                return f"must be finite, got {v!r}"
        if self.lo is not None and isinstance(v, (int, float)) and not (self.lo <= v <= self.hi):
            return f"{v!r} is outside [{self.lo}, {self.hi}]"
        if self.choices and v not in self.choices:
            return f"{v!r} is not one of {list(self.choices)}"
        if self.check is not None:
            return self.check(v)
        return None


def param(default, description: str, lo=None, hi=None, *, read_only: bool = False,
          choices=None, check=None, dynamic: bool = False):
    """A configuration field: its :class:`Spec` rides in the field's metadata."""
    spec = Spec(default, description, lo, hi, read_only, tuple(choices) if choices else None,
                check, dynamic)
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda d=tuple(default): list(d),
                                 metadata={"spec": spec})
    return dataclasses.field(default=default, metadata={"spec": spec})


def specs_of(cls) -> dict[str, Spec]:
    """The fields' specs, in declaration order."""
    return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls) if "spec" in f.metadata}


def check(cfg) -> None:
    """ValueError naming the first field of ``cfg`` that is not valid."""
    for name, spec in specs_of(type(cfg)).items():
        why = spec.reason(getattr(cfg, name))
        if why:
            raise ValueError(f"{name}: {why}")


def build(cls, values: dict | None = None, **kw):
    """A configuration from values (unknown names refused), checked."""
    given = dict(values or {}, **kw)
    specs = specs_of(cls)
    unknown = set(given) - set(specs)
    if unknown:
        raise ValueError(f"unknown settings {sorted(unknown)} (known: {sorted(specs)})")
    cfg = cls(**given)
    check(cfg)
    return cfg


def usage(prog: str, specs: dict[str, Spec], about: str = "") -> str:
    """``--help`` text: every parameter with its default, range and meaning."""
    lines = [f"usage: {prog} [--ros-args -p NAME:=VALUE ... -r __ns:=/NAMESPACE ...]", ""]
    if about:
        lines += [about.strip(), ""]
    lines.append("parameters (set at start with -p NAME:=VALUE, later with ros2 param set;")
    lines.append("write SI micro-values with a decimal point, 1.0e-5, not 1e-5):")
    for name, s in specs.items():
        lines.append(f"  {name} (default {s.default!r}{_extras(s, '; ')})")
        lines.append(f"      {s.description}")
    return "\n".join(lines)


def _extras(s: Spec, lead: str) -> str:
    extra = []
    if s.lo is not None:
        extra.append(f"[{s.lo:g}, {s.hi:g}]")
    if s.choices:
        extra.append("one of " + "|".join(map(str, s.choices)))
    if s.read_only:
        extra.append("read-only after start")
    return (lead + "; ".join(extra)) if extra else ""


def docs_table(specs: dict[str, Spec]) -> str:
    """The Markdown table of docs/interfaces.md for these parameters."""
    rows = ["| parameter | default | range | meaning |", "|---|---|---|---|"]
    for name, s in specs.items():
        rng = []
        if s.lo is not None:
            rng.append(f"{s.lo:g} … {s.hi:g}")
        if s.choices:
            rng.append(", ".join(f"`{c}`" for c in s.choices))
        ro = " (read-only)" if s.read_only else ""
        desc = s.description.replace("|", "\\|")
        rows.append(f"| `{name}` | `{s.default!r}` | {'; '.join(rng)} | {desc}{ro} |")
    return "\n".join(rows)
