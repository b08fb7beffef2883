"""The study store: every finished evaluation of a study, in an SQLite file
in the study's output folder (``study.sqlite``).

One row per evaluation, written by the client (never by a worker) as the
result arrives and committed at once, so a study killed at any moment keeps
everything that had finished.  A row holds the evaluation's kind (which
function), its inputs (canonical JSON) and their SHA-256 (the key), the
outputs (JSON), the status, the reason of a failure, the wall time on the
worker, the worker's name, the code version and the order of arrival.

Statuses:

* ``ok``: the outputs;
* ``failed``: the evaluation raised (a pure function of its inputs fails
  again on the same inputs: a resumed study takes the failure as it is);
* ``timeout`` / ``lost``: past its time budget, or its worker went away
  too often (they depend on the machine, not on the inputs: a resumed study
  runs them again).

Floats go through JSON with Python's shortest repr, which reads back to the
same double, so a result read from the store is bit for bit the one that
was computed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

FILE = "study.sqlite"
FINAL = ("ok", "failed")        # statuses a resumed study does not run again

_SCHEMA = """
create table if not exists evaluations (
    key text primary key,
    kind text not null,
    inputs text not null,
    status text not null,
    outputs text,
    error text,
    wall_s real,
    worker text,
    code_version text,
    finished_unix real,
    seq integer not null
);
create index if not exists evaluations_kind on evaluations (kind);
create table if not exists meta (name text primary key, value text);
"""


def canonical(obj) -> str:
    """The JSON text the key is taken of: sorted keys, no spaces, floats
    by repr (NaN and infinities as JSON extensions, as json writes them)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def key_of(kind: str, inputs) -> str:
    return hashlib.sha256((kind + "\n" + canonical(inputs)).encode()).hexdigest()


def roundtrip(obj):
    """``obj`` as it reads back from the store (tuples become lists, numpy
    scalars Python numbers): what a study returns either way."""
    return json.loads(json.dumps(obj, default=_plain))


def _plain(o):
    if hasattr(o, "tolist"):            # numpy arrays and scalars
        return o.tolist()
    raise TypeError(f"not JSON: {type(o).__name__}")


@dataclass
class Record:
    key: str
    kind: str
    inputs: dict
    status: str
    outputs: object = None
    error: str = ""
    wall_s: float = math.nan
    worker: str = ""
    code_version: str = ""
    seq: int = 0

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class Store:
    """The evaluations of one study (``Store(folder)`` opens or creates
    ``folder/study.sqlite``)."""

    def __init__(self, folder, create: bool = True):
        folder = Path(folder)
        self.path = folder / FILE
        if not create and not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no study store here")
        folder.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=30.0)
        # write-ahead log: a commit is on disk when it returns, readers
        # (mml-study info while the study runs) do not block the writer
        self.db.execute("pragma journal_mode=wal")
        self.db.execute("pragma synchronous=normal")
        self.db.executescript(_SCHEMA)
        self.db.commit()
        row = self.db.execute("select max(seq) from evaluations").fetchone()
        self._seq = int(row[0] or 0)

    def close(self) -> None:
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ writing
    def put(self, rec: Record) -> Record:
        self._seq += 1
        rec.seq = self._seq
        self.db.execute(
            "insert or replace into evaluations values (?,?,?,?,?,?,?,?,?,?,?)",
            (rec.key, rec.kind, canonical(rec.inputs), rec.status,
             None if rec.outputs is None else json.dumps(rec.outputs, default=_plain),
             rec.error, rec.wall_s, rec.worker, rec.code_version, time.time(), rec.seq))
        self.db.commit()
        return rec

    def set_meta(self, **kv) -> None:
        for k, v in kv.items():
            self.db.execute("insert or replace into meta values (?, ?)", (k, json.dumps(v)))
        self.db.commit()

    # ------------------------------------------------------------ reading
    def meta(self) -> dict:
        return {k: json.loads(v) for k, v in self.db.execute("select name, value from meta")}

    def get(self, key: str) -> Record | None:
        row = self.db.execute("select * from evaluations where key = ?", (key,)).fetchone()
        return _record(row) if row else None

    def records(self, kind: str | None = None) -> list[Record]:
        q = "select * from evaluations" + (" where kind = ?" if kind else "") + " order by seq"
        return [_record(r) for r in self.db.execute(q, (kind,) if kind else ())]

    def counts(self) -> dict:
        """{kind: {status: n}}."""
        out: dict = {}
        for kind, status, n in self.db.execute(
                "select kind, status, count(*) from evaluations group by kind, status"):
            out.setdefault(kind, {})[status] = n
        return out


def _record(row) -> Record:
    (key, kind, inputs, status, outputs, error, wall_s, worker, version, _t, seq) = row
    return Record(key, kind, json.loads(inputs), status,
                  None if outputs is None else json.loads(outputs), error or "",
                  math.nan if wall_s is None else wall_s, worker or "", version or "", seq)


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The package's version and, in a git checkout, the commit (``+dirty``
    when the sources differ from it)."""
    from importlib import metadata
    try:
        v = metadata.version("mml_sim")
    except metadata.PackageNotFoundError:
        v = "unknown"
    here = Path(__file__).resolve().parent
    try:
        import subprocess
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        if rev.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--",
                                    str(here.parent)], capture_output=True, text=True, timeout=10)
            v += "+g" + rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, ValueError, subprocess.SubprocessError):
        pass
    return v


def worker_name() -> str:
    """Where an evaluation ran: the Dask worker's address, or host:pid."""
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        import socket
        return f"{socket.gethostname()}:{os.getpid()}"
