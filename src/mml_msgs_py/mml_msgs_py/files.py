"""Reading a user's file at the boundary, bounded (pure Python, no ROS).

The one loader of the JSON files a user names (a swimmer design, a coil
set): it reads at most ``limit`` + 1 bytes, so a device or a huge file is
refused at once instead of being read whole, and every way a file can be
wrong is one ``ValueError`` naming the file and the reason -- never a
traceback from deep inside a parser.
"""

from __future__ import annotations

import json
from pathlib import Path

# a design or coil file is a few kB; anything this large is not one
MAX_JSON_BYTES = 1 << 20
# integers with more digits than this are read as floats (1e400 -> inf,
# which the checks after this refuse as not finite) instead of as a
# 400-digit int that overflows later, far from the file
MAX_INT_DIGITS = 18


def _number(text: str):
    return int(text) if len(text.lstrip("-")) <= MAX_INT_DIGITS else float(text)


def load_json(path: str | Path, what: str = "file", limit: int = MAX_JSON_BYTES):
    """The JSON value in ``path``; ValueError("<what> <path>: <reason>") if
    it cannot be read, is larger than ``limit`` bytes, is not UTF-8 JSON, or
    nests deeper than the parser can follow."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            raw = f.read(limit + 1)
    except OSError as exc:
        raise ValueError(f"{what} {p}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > limit:
        raise ValueError(f"{what} {p}: larger than {limit} bytes, not a {what}")
    try:
        return json.loads(raw.decode("utf-8"), parse_int=_number)
    except UnicodeDecodeError:
        raise ValueError(f"{what} {p}: not UTF-8 text") from None
    except RecursionError:
        raise ValueError(f"{what} {p}: nested too deeply to be a {what}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} {p}: not JSON ({exc})") from None


def writable_dir(path: str | Path, what: str = "--out") -> Path:
    """``path`` as a folder this process can write into (made if missing),
    or ValueError("<what> <path>: <reason>") -- checked before a long run
    starts, not after it."""
    import os
    import tempfile
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=p, prefix=".mml-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {p}: cannot write there ({exc.strerror or exc})") from None
    return p


def writable_file(path: str | Path, what: str = "--report") -> Path:
    """``path`` as a file this process can write (its folder writable, the
    file itself if it exists), or ValueError."""
    import os
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {p}: is a folder, not a file")
    writable_dir(p.parent if str(p.parent) else ".", what)
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{what} {p}: not writable")
    return p


def check_range(name: str, value: float, lo: float, hi: float) -> float:
    """``value`` as a float within [lo, hi], or ValueError naming it."""
    import math
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{name}: {value!r} is outside [{lo:g}, {hi:g}]")
    return v
