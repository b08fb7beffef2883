"""Swimmer parameters and the paper's presets.

All inputs are SI: metres, N s m^-2 (drag per unit length), A m (magnetic
moment per unit length, the paper's M = Ms t w), N m rad^-1 (springs).

A swimmer is a planar chain of ``N`` straight segments, segment 1 being the
head.  Segment ``i`` has length ``l_i``, parallel and perpendicular
resistive-force coefficients ``xi_i``, ``eta_i`` (eq. 3), magnetisation per
unit length ``M_i`` (eq. 7; zero for the non-magnetic head) and joint ``i``
(between segments ``i`` and ``i+1``) a torsional spring ``kappa_i`` (eq. 2).
A joint whose spring is ``inf`` is rigid: the two segments then move as one
rigid body (this is how Appendix B glues the head to the first link).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = [
    "SwimmerParams",
    "MaterialTable1",
    "table1",
    "multilayer",
    "central_joint",
    "two_link",
    "PRESETS",
    "preset",
    "load_params",
]


# what a chain of this model can be: beyond these the numbers are not a
# micro-swimmer (and overflow far from the file that gave them)
MAX_SEGMENTS = 2000
BOUNDS = {"lengths": (1e-9, 1.0), "xi": (1e-12, 1e6), "eta": (1e-12, 1e6),
          "magnetization": (-1e3, 1e3), "kappa": (1e-30, 1e9)}


def _as_array(name: str, value: Any, n: int | None, *, allow_inf: bool = False,
              positive: bool = False, nonneg: bool = False) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: not a sequence of numbers ({exc})") from None
    if arr.size > MAX_SEGMENTS:
        raise ValueError(f"{name}: {arr.size} values, more than {MAX_SEGMENTS} segments")
    if n is not None and arr.shape != (n,):
        raise ValueError(f"{name}: expected {n} values, got {arr.size}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name}: contains NaN")
    if not allow_inf and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains an infinite value")
    if positive and np.any(arr <= 0):
        raise ValueError(f"{name}: every value must be > 0, got {arr.tolist()}")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{name}: every value must be >= 0, got {arr.tolist()}")
    lo, hi = BOUNDS.get(name, (-math.inf, math.inf))
    fin = arr[np.isfinite(arr)]
    if np.any(fin > hi) or np.any((fin < lo) & (fin != 0.0 if name == "magnetization" else True)):
        raise ValueError(f"{name}: values must lie in [{lo:g}, {hi:g}] (SI), got "
                         f"{fin.min():g} .. {fin.max():g}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class SwimmerParams:
    """Geometry and material of one swimmer (SI units).

    Parameters
    ----------
    lengths : (N,) array, m
        Segment lengths; segment 0 (index 0) is the head.
    xi, eta : (N,) arrays, N s m^-2
        Parallel / perpendicular drag per unit length (eq. 3).  The paper's
        head is isotropic: ``xi[0] == eta[0] == zeta_head``.
    magnetization : (N,) array, A m
        Magnetic moment per unit length along the segment axis (eq. 7,
        ``M = Ms t w``); 0 for a non-magnetic segment.
    kappa : (N-1,) array, N m rad^-1
        Spring of joint i between segments i and i+1 (eq. 2); ``inf`` makes
        the joint rigid.
    name : str
        Label used in reports.
    """

    lengths: np.ndarray
    xi: np.ndarray
    eta: np.ndarray
    magnetization: np.ndarray
    kappa: np.ndarray
    name: str = "custom"
    notes: str = ""

    def __post_init__(self) -> None:
        lengths = _as_array("lengths", self.lengths, None, positive=True)
        n = lengths.size
        if n < 1:
            raise ValueError("lengths: a swimmer needs at least one segment")
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "xi", _as_array("xi", self.xi, n, positive=True))
        object.__setattr__(self, "eta", _as_array("eta", self.eta, n, positive=True))
        object.__setattr__(self, "magnetization",
                           _as_array("magnetization", self.magnetization, n))
        object.__setattr__(self, "kappa",
                           _as_array("kappa", self.kappa, n - 1, allow_inf=True,
                                     positive=True))
        if not isinstance(self.name, str):
            raise ValueError("name: must be a string")

    # -- derived quantities -------------------------------------------------
    @property
    def n_segments(self) -> int:
        return int(self.lengths.size)

    @property
    def total_length(self) -> float:
        return float(self.lengths.sum())

    @property
    def has_head(self) -> bool:
        """Segment 0 is a head: its drag differs from the first tail segment's
        (a chain of equal segments, e.g. a headless rod, has none)."""
        return bool(self.n_segments > 1 and (self.xi[0] != self.xi[1] or
                                             self.eta[0] != self.eta[1]))

    @property
    def tail_length(self) -> float:
        """The slender filament's length: every segment after the head (the
        whole chain without one)."""
        return float(self.lengths[1:].sum() if self.has_head else self.lengths.sum())

    @property
    def rigid_joints(self) -> np.ndarray:
        return ~np.isfinite(self.kappa)

    def replace(self, **changes: Any) -> "SwimmerParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        def enc(a: np.ndarray) -> list:
            return [("inf" if math.isinf(v) else float(v)) for v in a]
        return {"name": self.name, "notes": self.notes,
                "lengths": enc(self.lengths), "xi": enc(self.xi),
                "eta": enc(self.eta), "magnetization": enc(self.magnetization),
                "kappa": enc(self.kappa)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SwimmerParams":
        if not isinstance(data, Mapping):
            raise ValueError("parameter file: expected a mapping at top level")
        known = {"name", "notes", "lengths", "xi", "eta", "magnetization", "kappa"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"parameter file: unknown keys {sorted(unknown)}")
        missing = {"lengths", "xi", "eta", "magnetization", "kappa"} - set(data)
        if missing:
            raise ValueError(f"parameter file: missing keys {sorted(missing)}")

        def dec(key: str) -> list:
            v = data[key]
            if not isinstance(v, list) or len(v) > MAX_SEGMENTS:
                raise ValueError(f"{key}: expected a list of at most {MAX_SEGMENTS} numbers")
            out = []
            for x in v:
                if isinstance(x, bool) or not isinstance(x, (int, float, str)):
                    raise ValueError(f"{key}: not a list of numbers (or \"inf\")")
                try:
                    out.append(float(x))
                except (ValueError, OverflowError):
                    raise ValueError(f"{key}: {x!r} is not a number") from None
            return out
        return cls(lengths=dec("lengths"), xi=dec("xi"), eta=dec("eta"),
                   magnetization=dec("magnetization"), kappa=dec("kappa"),
                   name=str(data.get("name", "custom")), notes=str(data.get("notes", "")))

    def __repr__(self) -> str:  # short and readable
        return (f"SwimmerParams(name={self.name!r}, N={self.n_segments}, "
                f"L={self.total_length * 1e6:.1f} um)")


@dataclass(frozen=True)
class MaterialTable1:
    """The values of Table 1 (SI) and the case-study text."""

    Ms: float = 8e5            # A/m, Permalloy saturation magnetisation
    E: float = 1e11            # Pa, Permalloy Young's modulus
    l_head: float = 10e-6      # m
    l_tail: float = 10e-6      # m, each tail segment
    w_tail: float = 1e-6       # m
    t_tail: float = 0.1e-6     # m
    zeta_head: float = 0.05    # N s m^-2
    zeta_perp: float = 12.4e-3  # N s m^-2
    zeta_par: float = 6.2e-3   # N s m^-2
    Bx: float = 0.01           # T
    By: float = 0.01           # T
    n_tail: int = 10

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{f.name}: must be a finite positive number, got {v!r}")


TABLE1 = MaterialTable1()


def _chain(m: MaterialTable1, n_tail: int, M_tail: float, kappa: np.ndarray,
           name: str, notes: str) -> SwimmerParams:
    l_seg = m.l_tail * m.n_tail / n_tail  # same total tail length when refined
    lengths = np.r_[m.l_head, np.full(n_tail, l_seg)]
    xi = np.r_[m.zeta_head, np.full(n_tail, m.zeta_par)]
    eta = np.r_[m.zeta_head, np.full(n_tail, m.zeta_perp)]
    mag = np.r_[0.0, np.full(n_tail, M_tail)]   # eqs. 6-7: the head is not magnetic
    return SwimmerParams(lengths, xi, eta, mag, kappa, name=name, notes=notes)


def _check_n_tail(n_tail: Any) -> int:
    if isinstance(n_tail, bool) or not isinstance(n_tail, (int, np.integer)) or n_tail < 1:
        raise ValueError(f"n_tail: must be a positive integer, got {n_tail!r}")
    return int(n_tail)


def table1(n_tail: int = 10, material: MaterialTable1 = TABLE1) -> SwimmerParams:
    """Table 1: a head and a Permalloy tail, kappa = EJ/l (eq. 2), M = Ms t w.

    ``n_tail`` refines the tail at fixed total length (the spring of each
    joint is then EJ / l_segment, the discrete-beam rule of eq. 2).
    """
    n_tail = _check_n_tail(n_tail)
    m = material
    l_seg = m.l_tail * m.n_tail / n_tail
    EJ = m.E * m.w_tail * m.t_tail ** 3 / 12.0            # J = w t^3 / 12
    M = m.Ms * m.t_tail * m.w_tail                         # M = Ms t w
    kappa = np.full(n_tail, EJ / l_seg)                    # eq. 2
    return _chain(m, n_tail, M, kappa, "table1",
                  "Table 1 of the paper: head + Permalloy tail")


# Multilayer of the Discussion: Permalloy core t1 = 50 nm (E1 = E), two Al
# coatings t2 = 25 nm, E2 = 70 GPa.
T1_CORE = 50e-9
T2_COAT = 25e-9
E2_AL = 70e9


def _ej_multilayer(m: MaterialTable1) -> float:
    """(EJ)_eff of the Discussion for the coated tri-layer."""
    t1, t2, E1, E2 = T1_CORE, T2_COAT, m.E, E2_AL
    return m.w_tail / 12.0 * (E1 * t1 ** 3 + 8.0 * E2 * ((t1 / 2 + t2) ** 3 - (t1 / 2) ** 3))


def _ej_core(m: MaterialTable1) -> float:
    return m.E * m.w_tail * T1_CORE ** 3 / 12.0


def multilayer(n_tail: int = 10, material: MaterialTable1 = TABLE1,
               magnetization: str = "core") -> SwimmerParams:
    """The multilayer tail of the Discussion: kappa = (EJ)_eff / l.

    ``magnetization='core'`` uses the text's M = Ms t1 w (only the 50 nm
    Permalloy core is magnetic).  ``'table1'`` keeps Table 1's M = Ms t w
    (t = 0.1 um, the total thickness), the other reading the report tests.
    """
    n_tail = _check_n_tail(n_tail)
    m = material
    if magnetization == "core":
        M = m.Ms * T1_CORE * m.w_tail
    elif magnetization == "table1":
        M = m.Ms * m.t_tail * m.w_tail
    else:
        raise ValueError(f"magnetization: 'core' or 'table1', got {magnetization!r}")
    l_seg = m.l_tail * m.n_tail / n_tail
    kappa = np.full(n_tail, _ej_multilayer(m) / l_seg)
    return _chain(m, n_tail, M, kappa, "multilayer" if magnetization == "core"
                  else "multilayer_table1_M",
                  f"Permalloy 50 nm + 2 x 25 nm Al, M read as {magnetization}")


def central_joint(n_tail: int = 10, material: MaterialTable1 = TABLE1,
                  gap: float = 10e-6, magnetization: str = "core") -> SwimmerParams:
    """The multilayer tail with the Al coating removed on a central ``gap``.

    Mapping onto the springs: joint j of the discrete beam stands for the
    stretch of tail of one segment length centred on it (from the middle of
    the segment before to the middle of the segment after), and the springs
    of a beam in series add compliances.  So
    ``kappa_j = 1 / integral(ds / EJ(s))`` over that stretch, with EJ(s) =
    (EJ)_core on the uncoated gap and (EJ)_eff elsewhere (the head joint's
    stretch is taken with the tail's EJ, as eq. 2 does).  With 10 tail
    segments the central joint (between tail segments 5 and 6) stands for
    exactly the 45-55 um gap: its spring is (EJ)_core / l, the others keep
    (EJ)_eff / l.  The magnetisation is unchanged (the core stays).
    """
    base = multilayer(n_tail, material, magnetization)
    m = material
    if not (math.isfinite(gap) and 0 < gap < m.l_tail * m.n_tail):
        raise ValueError(f"gap: must lie in (0, tail length), got {gap!r}")
    n_tail = base.n_segments - 1
    l_seg = m.l_tail * m.n_tail / n_tail
    L_tail = l_seg * n_tail
    ej_eff, ej_core = _ej_multilayer(m), _ej_core(m)
    g0, g1 = (L_tail - gap) / 2, (L_tail + gap) / 2
    kappa = np.empty(n_tail)
    for j in range(n_tail):           # joint j sits at s = j * l_seg along the tail
        a, b = j * l_seg - l_seg / 2, j * l_seg + l_seg / 2
        in_gap = max(0.0, min(b, g1) - max(a, g0))
        compliance = in_gap / ej_core + (l_seg - in_gap) / ej_eff
        kappa[j] = 1.0 / compliance
    return SwimmerParams(base.lengths, base.xi, base.eta, base.magnetization, kappa,
                         name="central_joint",
                         notes=f"multilayer with the coating removed on the central "
                               f"{gap * 1e6:g} um")


def two_link(material: MaterialTable1 = TABLE1, with_head: bool = True,
             ej: float | None = None) -> SwimmerParams:
    """The two-link swimmer of the mechanism section and Appendix B.

    Two rigid magnetic links of length 5 l (l = l_head = 10 um) joined by one
    spring; a passive head of length l is glued to the first link (a rigid
    joint, App. B's theta_2 = theta_1).  Total length and magnetisation as
    Table 1.  The spring concentrates the whole tail's bending compliance:
    ten joints of EJ/l in series give kappa = EJ / (10 l), unless ``ej`` is
    given.  ``with_head=False`` is the headless pair of Fig. 8 (dashed).
    """
    m = material
    l = m.l_head
    EJ = m.E * m.w_tail * m.t_tail ** 3 / 12.0 if ej is None else float(ej)
    M = m.Ms * m.t_tail * m.w_tail
    k = EJ / (10 * l)
    if with_head:
        return SwimmerParams([l, 5 * l, 5 * l], [m.zeta_head, m.zeta_par, m.zeta_par],
                             [m.zeta_head, m.zeta_perp, m.zeta_perp], [0.0, M, M],
                             [math.inf, k], name="two_link",
                             notes="App. B: head glued to link 1 (rigid joint), one spring")
    return SwimmerParams([5 * l, 5 * l], [m.zeta_par] * 2, [m.zeta_perp] * 2, [M, M], [k],
                         name="two_link_headless", notes="two links, no head")


PRESETS = {
    "table1": table1,
    "multilayer": multilayer,
    "central_joint": central_joint,
    "two_link": two_link,
}


def preset(name: str, **kwargs: Any) -> SwimmerParams:
    """Build a named preset (``table1``, ``multilayer``, ``central_joint``, ``two_link``)."""
    try:
        factory = PRESETS[name]
    except KeyError:
        raise ValueError(f"preset: unknown name {name!r}; choose from {sorted(PRESETS)}") from None
    return factory(**kwargs)


# a swimmer file is a few kB; anything this large is not one (e.g. /dev/zero)
MAX_PARAMS_FILE_BYTES = 1 << 20


def load_params(path: str | Path) -> SwimmerParams:
    """Read a swimmer from a JSON parameter file (the format of ``to_dict``),
    at most MAX_PARAMS_FILE_BYTES."""
    from mml_msgs_py.files import load_json
    data = load_json(path, "parameter file", MAX_PARAMS_FILE_BYTES)
    try:
        return SwimmerParams.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"parameter file {path}: {exc}") from None


def design_spec(spec: str):
    """'DESIGN[@x,y[,theta]]' -> (SwimmerParams, start or None): DESIGN a preset
    name or a JSON file (:func:`load_params`), the start of the head's free
    end in um and its direction in rad; the start in SI, (x, y) or
    (x, y, theta) as given (``straight_state(*start)`` takes either).  How the
    command line (``mml-sweep --swimmers``) and the swimmer node
    (``swimmers``) name a swimmer."""
    design, _, at = spec.partition("@")
    p = load_params(design) if design.endswith(".json") else preset(design)
    if not at:
        return p, None
    try:
        v = [float(c) for c in at.split(",")]
    except ValueError:
        v = []
    if len(v) not in (2, 3) or not all(math.isfinite(c) for c in v):
        raise ValueError("the start must be x,y[,theta] (um, um, rad)")
    return p, (v[0] * 1e-6, v[1] * 1e-6) + tuple(v[2:])
