"""ros2msg schema text of a message type, built from the installed .msg files,
exactly as rosbag2 (jazzy) writes it into MCAP (its local message
definition source):

* the type's own ``.msg`` file, as it is on disk;
* then each type it depends on, depth first, each once: a newline, a line of
  80 ``=``, ``MSG: <name>`` and that type's text (with its own dependencies
  after it).  A dependency is named as the field spells it (``std_msgs/Header``;
  a bare ``Point`` inside geometry_msgs is ``geometry_msgs/Point``), and the
  dependencies of one text come in sorted order of those names;
* the field types are found the way rosbag2 finds them: the first word of a
  line (skipping leading blanks), with an optional ``[...]`` after it and
  then whitespace; primitive types are not dependencies.

Foxglove's and Lichtblick's parsers look dependencies up by the name the
field uses, so the ``MSG:`` lines must spell it the same way.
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


# a field's type: first word of a line, optional array suffix, then whitespace
FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")


def dependencies(pkg: str, text: str) -> list[str]:
    """The non-primitive field types of a .msg text, named as rosbag2 names
    them, in sorted order."""
    deps = set()
    for m in FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{pkg}/{t}")
    return sorted(deps)


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """The ros2msg schema text of ``type_name`` ('pkg/msg/Type')."""
    seen: set[str] = set()

    def expand(pkg: str, name: str) -> str:
        text = msg_text(pkg, name)
        out = [text]
        for dep in dependencies(pkg, text):
            if dep in seen:
                continue
            seen.add(dep)
            out.append(f"\n{SEPARATOR}\nMSG: {dep}\n")
            out.append(expand(*normalise(dep)))
        return "".join(out)

    return expand(*normalise(type_name))
