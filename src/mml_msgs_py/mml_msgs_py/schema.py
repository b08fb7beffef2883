"""ros2msg schema text of a message type, built from the installed .msg files.

The text rosbag2's MCAP storage writes: the type's own ``.msg`` text, then
every type it depends on (recursively, each once), each after a line of 80
``=`` and ``MSG: pkg/msg/Type``.
"""

from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}
SEPARATOR = "=" * 80


def _share_dirs() -> list[Path]:
    dirs = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share")
    import sys
    dirs.append(Path(sys.prefix) / "share")
    return dirs


def normalise(type_name: str) -> tuple[str, str]:
    """('pkg', 'Type') of 'pkg/msg/Type' or 'pkg/Type'."""
    parts = type_name.strip().split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"type name: expected 'pkg/msg/Type', got {type_name!r}")


@lru_cache(maxsize=None)
def msg_path(pkg: str, name: str) -> Path:
    for share in _share_dirs():
        p = share / pkg / "msg" / f"{name}.msg"
        if p.is_file():
            return p
    try:
        from ament_index_python.packages import get_package_share_directory
        p = Path(get_package_share_directory(pkg)) / "msg" / f"{name}.msg"
        if p.is_file():
            return p
    except Exception:  # noqa: BLE001 - lookup failure is reported below
        pass
    raise LookupError(f"no .msg file for {pkg}/msg/{name} (is the package installed?)")


@lru_cache(maxsize=None)
def msg_text(pkg: str, name: str) -> str:
    return msg_path(pkg, name).read_text()


def dependencies(pkg: str, text: str) -> list[tuple[str, str]]:
    """Non-primitive field types of a .msg text, in order of appearance."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2 or "=" in tokens[1]:
            continue  # not a field, or a constant (TYPE NAME=VALUE)
        ftype = tokens[0]
        base = re.sub(r"\[.*\]$", "", ftype)
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES or base.startswith("string<=") or base.startswith("wstring<="):
            continue
        if base == "Header":
            dep = ("std_msgs", "Header")
        elif "/" in base:
            dep = normalise(base)
        else:
            dep = (pkg, base)
        if dep not in out:
            out.append(dep)
    return out


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """The ros2msg schema text of ``type_name`` ('pkg/msg/Type')."""
    pkg, name = normalise(type_name)
    top = msg_text(pkg, name)
    seen = {(pkg, name)}
    order: list[tuple[str, str]] = []

    def visit(p: str, n: str, text: str) -> None:
        for dep in dependencies(p, text):
            if dep in seen:
                continue
            seen.add(dep)
            order.append(dep)
            visit(dep[0], dep[1], msg_text(*dep))

    visit(pkg, name, top)
    parts = [top.rstrip("\n")]
    for p, n in order:
        parts.append(f"{SEPARATOR}\nMSG: {p}/msg/{n}\n{msg_text(p, n).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"
