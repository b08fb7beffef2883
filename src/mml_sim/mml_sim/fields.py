"""Uniform magnetic field waveforms B(t) = (Bx, By), tesla (eqs. 11, 13-15),
and one in space, (Bx, By, Bz), for the 3D chain (:class:`Conical`).

A waveform is separate from its effect on the swimmer: the model turns B
into torques.  Every waveform is a callable ``B(t)`` returning a (2,) array
(or (K, 2) for an array of times) and may list the times where it jumps
(``breakpoints(t0, t1)``) so integrators restart there.

The same classes serve the offline tools and the field generator node.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

__all__ = ["Waveform", "Constant", "Oscillating", "RotatingAxis", "AbruptTurn", "Conical",
           "Steered", "UserField", "SampledHold", "SampleTrack", "circle_heading",
           "turn_heading", "SpatialField", "LinearGradient", "Oscillating3D", "Steered3D",
           "axis_and_normal"]


def _finite(name: str, v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not a number ({v!r})") from None
    if not math.isfinite(f):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    return f


def _positive(name: str, v) -> float:
    f = _finite(name, v)
    if f <= 0:
        raise ValueError(f"{name}: must be > 0, got {v!r}")
    return f


class Waveform:
    """Base class: subclasses implement ``value(t)`` for scalar t."""

    def value(self, t: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, t):
        if np.ndim(t) == 0:
            return self.value(float(t))
        return np.array([self.value(float(tt)) for tt in np.asarray(t)])

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        return []

    def values(self, ts: np.ndarray) -> np.ndarray:
        """B at several times, shape (len(ts), 2); subclasses may vectorise."""
        return np.array([self.value(float(t)) for t in ts])

    def rate(self, t: float) -> np.ndarray:
        """dB/dt (T/s) where the waveform is smooth; default: one-sided difference."""
        d = 1e-7
        return (self.value(t + d) - self.value(t)) / d


class Constant(Waveform):
    """B(t) = (Bx, By)."""

    def __init__(self, Bx: float, By: float = 0.0):
        self.B = np.array([_finite("Bx", Bx), _finite("By", By)])

    def value(self, t):
        return self.B

    def rate(self, t):
        return np.zeros(2)


class Oscillating(Waveform):
    """Eq. 11: B(t) = (Bx, By sin(omega t + phase)), omega = 2 pi f."""

    def __init__(self, Bx: float = 0.01, By: float = 0.01, frequency_hz: float = 8.0,
                 phase: float = 0.0):
        self.Bx = _finite("Bx", Bx)
        self.By = _finite("By", By)
        self.f = _positive("frequency_hz", frequency_hz)
        self.phase = _finite("phase", phase)
        self.omega = 2 * math.pi * self.f

    @property
    def period(self) -> float:
        return 1.0 / self.f

    def value(self, t):
        return np.array([self.Bx, self.By * math.sin(self.omega * t + self.phase)])

    def rate(self, t):
        return np.array([0.0, self.By * self.omega * math.cos(self.omega * t + self.phase)])

    def values(self, ts):
        ts = np.asarray(ts, dtype=float)
        out = np.empty(ts.shape + (2,))
        out[..., 0] = self.Bx
        out[..., 1] = np.sin(self.omega * ts + self.phase)
        out[..., 1] *= self.By
        return out


def circle_heading(t: float, T_max: float) -> float:
    """Eq. 14: theta(t) = 2 pi t / T_max."""
    return 2 * math.pi * t / T_max


def turn_heading(t: float, T_max: float) -> float:
    """Eq. 15: theta(t) = pi/4 (1 + tanh(30 (t / T_max - 1/2)))."""
    return math.pi / 4 * (1 + math.tanh(30 * (t / T_max - 0.5)))


class Steered(Waveform):
    """Eq. 13: B = B_par e_theta(t) + B_perp sin(omega t) e_theta(t)^perp.

    ``heading`` is a function theta(t) (rad); ``headings``, if given, the
    same function of an array of times (then :meth:`values` is vectorised).
    """

    def __init__(self, heading: Callable[[float], float], B_par: float = 0.01,
                 B_perp: float = 0.01, frequency_hz: float = 8.0, phase: float = 0.0,
                 headings: Callable | None = None):
        if not callable(heading):
            raise ValueError("heading: must be callable theta(t)")
        if headings is not None and not callable(headings):
            raise ValueError("headings: must be callable theta(ts) on an array of times")
        self.heading = heading
        self.headings = headings
        self.B_par = _finite("B_par", B_par)
        self.B_perp = _finite("B_perp", B_perp)
        self.f = _positive("frequency_hz", frequency_hz)
        self.omega = 2 * math.pi * self.f
        self.phase = _finite("phase", phase)

    def value(self, t):
        th = self.heading(t)
        c, s = math.cos(th), math.sin(th)
        osc = self.B_perp * math.sin(self.omega * t + self.phase)
        return np.array([self.B_par * c - osc * s, self.B_par * s + osc * c])

    def values(self, ts):
        if self.headings is None:
            return super().values(ts)
        ts = np.asarray(ts, dtype=float)
        th = np.asarray(self.headings(ts), dtype=float)
        c, s = np.cos(th), np.sin(th)
        osc = np.sin(self.omega * ts + self.phase)
        osc *= self.B_perp
        out = np.empty(ts.shape + (2,))
        out[..., 0] = self.B_par * c - osc * s
        out[..., 1] = self.B_par * s + osc * c
        return out

    def heading_rate(self, t: float) -> float:
        d = 1e-6
        return (self.heading(t + d) - self.heading(t - d)) / (2 * d)

    def rates(self, ts) -> np.ndarray | None:
        """dB/dt at the times ts (K, 2), vectorised like :meth:`values`
        (the heading's rate by the same central difference); None without
        ``headings``."""
        if self.headings is None:
            return None
        ts = np.asarray(ts, dtype=float)
        d = 1e-6
        th = np.asarray(self.headings(ts), dtype=float)
        dth = (np.asarray(self.headings(ts + d), dtype=float)
               - np.asarray(self.headings(ts - d), dtype=float)) / (2 * d)
        c, s = np.cos(th), np.sin(th)
        ph = self.omega * ts + self.phase
        osc = self.B_perp * np.sin(ph)
        dosc = self.B_perp * self.omega * np.cos(ph)
        out = np.empty(ts.shape + (2,))
        out[..., 0] = -self.B_par * dth * s - dosc * s - osc * dth * c
        out[..., 1] = self.B_par * dth * c + dosc * c - osc * dth * s
        return out

    def rate(self, t):
        th, dth = self.heading(t), self.heading_rate(t)
        c, s = math.cos(th), math.sin(th)
        ph = self.omega * t + self.phase
        osc = self.B_perp * math.sin(ph)
        dosc = self.B_perp * self.omega * math.cos(ph)
        # d/dt (B_par e + osc e_perp) = B_par th' e_perp + osc' e_perp - osc th' e
        return np.array([-self.B_par * dth * s - dosc * s - osc * dth * c,
                         self.B_par * dth * c + dosc * c - osc * dth * s])


class RotatingAxis(Steered):
    """Eqs. 13-14: the oscillation axis turns at 2 pi / T_max (circles)."""

    def __init__(self, B_par=0.01, B_perp=0.01, frequency_hz=8.0, T_max=40.0):
        self.T_max = _positive("T_max", T_max)
        super().__init__(lambda t: circle_heading(t, self.T_max), B_par, B_perp, frequency_hz)

    def heading_rate(self, t):
        return 2 * math.pi / self.T_max


class AbruptTurn(Steered):
    """Eqs. 13 and 15: the axis jumps from 0 to pi/2 around T_max / 2."""

    def __init__(self, B_par=0.01, B_perp=0.01, frequency_hz=8.0, T_max=10.0):
        self.T_max = _positive("T_max", T_max)
        super().__init__(lambda t: turn_heading(t, self.T_max), B_par, B_perp, frequency_hz)

    def heading_rate(self, t):
        x = 30 * (t / self.T_max - 0.5)
        return math.pi / 4 * 30 / self.T_max / math.cosh(x) ** 2


class Conical(Waveform):
    """A field in space precessing about an axis n (the corkscrew and
    helical modes of 3D coil systems): B(t) = B_axis n + B_rot (cos(wt) u +
    sin(wt) v), (u, v, n) right-handed, so it turns positively about n;
    B_axis = 0 is a field rotating in the plane normal to n.  Values are (3,)
    arrays: for the 3D chain (:mod:`mml_sim.model.chain3d`), not the planar
    model.  The default axis is x, with u = y and v = z."""

    def __init__(self, B_axis: float = 0.01, B_rot: float = 0.01, frequency_hz: float = 8.0,
                 axis=(1.0, 0.0, 0.0), phase: float = 0.0):
        self.B_axis = _finite("B_axis", B_axis)
        self.B_rot = _finite("B_rot", B_rot)
        self.f = _positive("frequency_hz", frequency_hz)
        self.omega = 2 * math.pi * self.f
        self.phase = _finite("phase", phase)
        try:
            n = np.array(axis, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"axis: expected three numbers, got {axis!r}") from None
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            raise ValueError(f"axis: expected a finite nonzero 3-vector, got {axis!r}")
        n = n / np.linalg.norm(n)
        # u: the world axis least aligned with n, made normal to it
        ref = np.eye(3)[int(np.argmin(np.abs(n)))] if abs(n[0]) < 0.9 else np.array([0., 1., 0.])
        u = ref - (ref @ n) * n
        u /= np.linalg.norm(u)
        self.n, self.u, self.v = n, u, np.cross(n, u)

    @property
    def period(self) -> float:
        return 1.0 / self.f

    @property
    def cone_half_angle(self) -> float:
        """The angle between B and the axis (rad)."""
        return math.atan2(abs(self.B_rot), self.B_axis)

    def value(self, t):
        ph = self.omega * t + self.phase
        return self.B_axis * self.n + self.B_rot * (math.cos(ph) * self.u + math.sin(ph) * self.v)

    def rate(self, t):
        ph = self.omega * t + self.phase
        return self.B_rot * self.omega * (-math.sin(ph) * self.u + math.cos(ph) * self.v)


class Oscillating3D(Waveform):
    """Eq. 11 about any axis in space: B(t) = Bx a + By sin(omega t + phase) n
    for a unit axis a (the mean field, along which the swimmer swims) and a
    unit normal n of it (the stroke's plane is spanned by a and n; n is made
    normal to a).  With a = x and n = y it is :class:`Oscillating` with
    Bz = 0.  Values are (3,) arrays, for the 3D chain
    (:mod:`mml_sim.model.chain3d`)."""

    def __init__(self, Bx: float = 0.01, By: float = 0.01, frequency_hz: float = 8.0,
                 axis=(1.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), phase: float = 0.0):
        self.Bx = _finite("Bx", Bx)
        self.By = _finite("By", By)
        self.f = _positive("frequency_hz", frequency_hz)
        self.phase = _finite("phase", phase)
        self.omega = 2 * math.pi * self.f
        self.a, self.n = axis_and_normal(axis, normal)

    @property
    def period(self) -> float:
        return 1.0 / self.f

    def value(self, t):
        return self.Bx * self.a + (self.By * math.sin(self.omega * t + self.phase)) * self.n

    def rate(self, t):
        return (self.By * self.omega * math.cos(self.omega * t + self.phase)) * self.n


class Steered3D(Waveform):
    """Eq. 13 tilted out of the plane: B = B_par a + B_perp sin(omega t) n with
    the axis a = (cos e cos th, cos e sin th, sin e) at heading th and
    elevation e, and n = (-sin th, cos th, 0) horizontal, so that the stroke
    stays in the plane of a and n (at e = 0 it is :class:`Steered` with
    Bz = 0).  ``heading()`` and ``elevation()`` are read at each value
    (held values: the generator's steer mode in space)."""

    def __init__(self, heading: Callable[[], float], elevation: Callable[[], float],
                 B_par: float = 0.01, B_perp: float = 0.01, frequency_hz: float = 8.0,
                 phase: float = 0.0):
        self.heading, self.elevation = heading, elevation
        self.B_par = _finite("B_par", B_par)
        self.B_perp = _finite("B_perp", B_perp)
        self.f = _positive("frequency_hz", frequency_hz)
        self.omega = 2 * math.pi * self.f
        self.phase = _finite("phase", phase)

    def _frame(self):
        th, e = self.heading(), self.elevation()
        c, s, ce = math.cos(th), math.sin(th), math.cos(e)
        return np.array([ce * c, ce * s, math.sin(e)]), np.array([-s, c, 0.0])

    def value(self, t):
        a, n = self._frame()
        return self.B_par * a + (self.B_perp * math.sin(self.omega * t + self.phase)) * n

    def rate(self, t):
        _, n = self._frame()
        return (self.B_perp * self.omega * math.cos(self.omega * t + self.phase)) * n


def axis_and_normal(axis, normal):
    """(a, n): the unit axis and the unit normal of it nearest ``normal``, or
    ValueError (a zero or non-finite axis, a normal along the axis)."""
    out = []
    for name, v in (("axis", axis), ("normal", normal)):
        try:
            x = np.array(v, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected three numbers, got {v!r}") from None
        if x.shape != (3,) or not np.all(np.isfinite(x)) or not np.linalg.norm(x) > 0:
            raise ValueError(f"{name}: expected a finite nonzero 3-vector, got {v!r}")
        out.append(x / np.linalg.norm(x))
    a, n = out
    n = n - (n @ a) * a
    if not np.linalg.norm(n) > 1e-9:
        raise ValueError(f"normal: must not lie along the axis, got {normal!r}")
    return a, n / np.linalg.norm(n)


class UserField(Waveform):
    """Any user function ``f(t) -> (Bx, By)``."""

    def __init__(self, fn: Callable[[float], Sequence[float]], breakpoints=()):
        if not callable(fn):
            raise ValueError("fn: must be callable")
        self.fn = fn
        self._bp = sorted(float(b) for b in breakpoints)

    def value(self, t):
        v = np.asarray(self.fn(t), dtype=float).reshape(-1)
        if v.shape != (2,):
            raise ValueError(f"user field returned shape {v.shape}, expected (2,)")
        return v

    def breakpoints(self, t0, t1):
        return [b for b in self._bp if t0 < b < t1]


class SampledHold(Waveform):
    """A sampled sequence held between samples (zero-order hold).

    ``times`` (K,) increasing, ``values`` (K, 2).  Before the first sample
    the field is the first value.  This is what the swimmer node receives.
    """

    def __init__(self, times, values):
        t = np.asarray(times, dtype=float).reshape(-1)
        v = np.asarray(values, dtype=float)
        if v.shape != (t.size, 2):
            raise ValueError(f"values: expected shape ({t.size}, 2), got {v.shape}")
        if t.size == 0:
            raise ValueError("times: need at least one sample")
        if np.any(np.diff(t) <= 0):
            raise ValueError("times: must be strictly increasing")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("times/values: must be finite")
        self.t, self.v = t, v

    @classmethod
    def sample(cls, wave: Waveform, t0: float, t1: float, rate_hz: float) -> "SampledHold":
        n = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
        times = t0 + np.arange(n) / rate_hz
        return cls(times, wave(times))

    def value(self, t):
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return self.v[max(i, 0)]

    def rate(self, t):
        return np.zeros(2)   # piecewise constant between breakpoints

    def breakpoints(self, t0, t1):
        return [float(x) for x in self.t if t0 < x < t1]


class SampleTrack(Waveform):
    """A growing stream of stamped field samples, interpolated between them.

    This is the input of the swimmer in lockstep (``mml/field/samples``,
    ``trajectory_msgs/JointTrajectory``) and follows that message's
    convention (as ros2_control's trajectory controller reads it): between
    two samples that both carry a rate dB/dt the field is the cubic Hermite
    polynomial through the two values and rates (C1); where either lacks one
    it is linear.  Before the first sample the first value holds, after the
    last the last one.  Times are integer nanoseconds of simulated time.

    ``horizon_ns`` is the newest sample's time: the input is known up to it.
    ``dims``: the field's components (2 for the planar model, 3 in space).
    """

    def __init__(self, dims: int = 2):
        if dims not in (2, 3):
            raise ValueError(f"dims: 2 or 3, got {dims!r}")
        self.dims = dims
        self.t_ns = np.zeros(0, dtype=np.int64)
        self.t = np.zeros(0)
        self.B = np.zeros((0, dims))
        self.dB = np.zeros((0, dims))
        self.has_rate = np.zeros(0, dtype=bool)
        # per interval i: B(t) = c0 + u (c1 + u (c2 + u c3)), u = (t - t_i) / h_i
        self._coef = np.zeros((0, 4, dims))
        self._inv_h = np.zeros(0)
        self.spacing_ns = 0          # between the two newest samples (0: fewer than two)

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def horizon_ns(self) -> int | None:
        return int(self.t_ns[-1]) if self.t_ns.size else None

    @staticmethod
    def check(times_ns, B, dB=None, dims: int = 2):
        """The validated arrays (times (K,) int64, B (K, dims), dB (K, dims)
        or None), or ValueError naming what is wrong."""
        t = np.asarray(times_ns)
        if t.ndim != 1 or t.size == 0:
            raise ValueError("samples: need at least one sample time")
        if not np.issubdtype(t.dtype, np.integer):
            raise ValueError("samples: times must be integer nanoseconds")
        t = t.astype(np.int64)
        if np.any(np.diff(t) <= 0):
            raise ValueError("samples: times must be strictly increasing")
        b = np.asarray(B, dtype=float)
        if b.shape != (t.size, dims) or not np.all(np.isfinite(b)):
            raise ValueError(f"samples: values must be finite, shape ({t.size}, {dims})")
        if dB is not None:
            d = np.asarray(dB, dtype=float)
            if d.shape != (t.size, dims) or not np.all(np.isfinite(d)):
                raise ValueError(f"samples: rates must be finite, shape ({t.size}, {dims})")
            dB = d
        return t, b, dB

    def extend(self, times_ns, B, dB=None) -> None:
        """Append samples after the horizon (ValueError and no change if not)."""
        t, b, d = self.check(times_ns, B, dB, self.dims)
        if self.t_ns.size and t[0] <= self.t_ns[-1]:
            raise ValueError(f"samples: first time {int(t[0])} ns is not after the horizon "
                             f"{int(self.t_ns[-1])} ns")
        n0 = self.t_ns.size
        self.t_ns = np.concatenate([self.t_ns, t])
        self.t = self.t_ns * 1e-9
        self.B = np.concatenate([self.B, b])
        self.dB = np.concatenate([self.dB, np.zeros_like(b) if d is None else d])
        self.has_rate = np.concatenate([self.has_rate, np.full(t.size, d is not None)])
        self._add_coefficients(max(n0 - 1, 0))
        if self.t_ns.size > 1:
            self.spacing_ns = int(self.t_ns[-1] - self.t_ns[-2])

    def _add_coefficients(self, i0: int) -> None:
        """The cubic of every interval from i0 on (the older ones are kept)."""
        i = np.arange(i0, self.t.size - 1)
        h = (self.t[i + 1] - self.t[i])[:, None]
        B0, B1 = self.B[i], self.B[i + 1]
        # an interval without both rates is linear: Hermite with both end
        # slopes equal to the chord reduces to it exactly
        both = (self.has_rate[i] & self.has_rate[i + 1])[:, None]
        chord = B1 - B0
        m0 = np.where(both, self.dB[i] * h, chord)
        m1 = np.where(both, self.dB[i + 1] * h, chord)
        coef = np.stack([B0, m0, 3 * chord - 2 * m0 - m1, m0 + m1 - 2 * chord], 1)
        self._coef = np.concatenate([self._coef[:i0], coef])
        self._inv_h = np.concatenate([self._inv_h[:i0], 1.0 / h[:, 0]])

    def drop_before(self, t_ns: int) -> None:
        """Forget samples no longer needed for times >= t_ns (keeps the one at
        or before t_ns, so values there are unchanged)."""
        i = int(np.searchsorted(self.t_ns, t_ns, side="right")) - 1
        if i > 0:
            self.t_ns, self.t = self.t_ns[i:], self.t[i:]
            self.B, self.dB, self.has_rate = self.B[i:], self.dB[i:], self.has_rate[i:]
            self._coef, self._inv_h = self._coef[i:], self._inv_h[i:]

    def values(self, ts):
        ts = np.asarray(ts, dtype=float).reshape(-1)
        n = self.t.size
        if n == 0:
            return np.zeros((ts.size, self.dims))
        if n == 1:
            return np.repeat(self.B[:1], ts.size, axis=0)
        # (np.minimum / np.maximum: the same numbers as np.clip, without its
        # wrapper's cost, which was a third of a call)
        i = np.minimum(np.maximum(np.searchsorted(self.t, ts, side="right") - 1, 0), n - 2)
        u = np.minimum(np.maximum((ts - self.t[i]) * self._inv_h[i], 0.0), 1.0)[:, None]
        c = self._coef[i]
        return c[:, 0] + u * (c[:, 1] + u * (c[:, 2] + u * c[:, 3]))

    def value(self, t):
        return self.values(np.array([t]))[0]


class SpatialField(Waveform):
    """A field that varies in space as well as time, B(x, t) (beyond the
    paper, whose field is uniform).  Subclasses implement
    ``at(t, X) -> (B (K, 2), G (K, 2, 2))`` at points X (K, 2) (m), with
    G[k, i, j] = dB_i / dx_j (T/m); ``value(t)`` is the field at the
    origin (for plots and the integrator's approximate Jacobian).  A static
    magnetic field in free space is curl- and divergence-free: G symmetric
    and traceless in the plane when B has no z-dependence."""

    def at(self, t: float, X: np.ndarray):  # pragma: no cover - abstract
        raise NotImplementedError

    def value(self, t):
        B, _ = self.at(t, np.zeros((1, 2)))
        return B[0]


class LinearGradient(SpatialField):
    """B(x, t) = base(t) + G (x - origin): a uniform waveform plus a constant
    gradient (a Maxwell pair's, or an eMNS's near its centre).  ``G`` must be
    symmetric (curl-free) and traceless (divergence-free) to rounding."""

    def __init__(self, base: Waveform, gradient_t_per_m, origin_m=(0.0, 0.0)):
        if not callable(base):
            raise ValueError("base: must be a waveform B(t)")
        G = np.asarray(gradient_t_per_m, dtype=float)
        if G.shape != (2, 2) or not np.all(np.isfinite(G)):
            raise ValueError("gradient_t_per_m: expected a finite 2 x 2 matrix (T/m)")
        scale = max(1e-30, float(np.abs(G).max()))
        if abs(G[0, 1] - G[1, 0]) > 1e-9 * scale or abs(G[0, 0] + G[1, 1]) > 1e-9 * scale:
            raise ValueError("gradient_t_per_m: a free-space field has a symmetric, traceless "
                             "gradient (curl B = 0, div B = 0)")
        self.base, self.G = base, G
        self.origin = np.asarray(origin_m, dtype=float).reshape(2)
        self.period = getattr(base, "period", None)

    linear = True     # B0(t) + G x: the compiled Radau step takes it (RadauCore)

    def at(self, t, X):
        X = np.asarray(X, dtype=float).reshape(-1, 2)
        B = np.asarray(self.base(t), dtype=float) + (X - self.origin) @ self.G.T
        return B, np.broadcast_to(self.G, (len(X), 2, 2))

    def values(self, ts):
        """The field at the origin at the times ts (K, 2)."""
        values = getattr(self.base, "values", None)
        base = (np.asarray(values(ts), dtype=float) if values is not None
                else np.array([np.asarray(self.base(float(t)), dtype=float) for t in ts]))
        return base + (-self.origin) @ self.G.T

    def rate(self, t):
        return np.asarray(self.base.rate(t), dtype=float) if hasattr(self.base, "rate") \
            else super().rate(t)

    def breakpoints(self, t0, t1):
        bp = getattr(self.base, "breakpoints", None)
        return bp(t0, t1) if bp else []
