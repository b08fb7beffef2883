"""The coil system: coil geometry, the field the coils make, currents for a
wanted field (these three in :mod:`.coilset`, described there and
re-exported here), and the amplifiers that drive them (no rclpy).

* :class:`CoilDriver` -- the amplifiers and coils in time: each coil obeys
  L di/dt = V - R i; a PI current loop (bandwidth ``bandwidth_hz``, the
  pole-zero cancelling gains Kp = w L, Ki = w R) sets V, clipped to
  +-V_max; dissipation i^2 R heats a lumped thermal mass (heat capacity C,
  thermal resistance R_th to ambient) and above ``t_warn_c`` the current
  limit derates linearly to zero at ``t_max_c``.  ``apply(B_cmd, dt)`` has
  the interface of :class:`.coil.CoilLimits`: the generator asks for a field
  and gets the one the actual currents make.

Mutual inductance between the coils is neglected (each amplifier's current
loop rejects it as a disturbance well inside its bandwidth).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .coilset import (ALPHA_CU, MU0, PRESETS, RHO_CU, Coil, CoilSet,
                      coil_from_dict, coilset_from_dict, emns8, helmholtz, load_coilset,
                      loop_field)

__all__ = ["ALPHA_CU", "MU0", "PRESETS", "RHO_CU", "Coil", "CoilSet", "coil_from_dict",
           "coilset_from_dict", "emns8", "helmholtz", "load_coilset", "loop_field",
           "BASE_STEP_S", "SUB_STEPS", "CoilDriver", "frequency_response", "plots", "main"]


# ----------------------------------------------------------- the amplifiers
# the coils' time grid: every interval they run is a whole number of these
# (a remainder is carried over), so that the exact transitions of the
# intervals a timer gives can be cached (10 us: 1/5 of the 20 kHz loop tick)
BASE_STEP_S = 1e-5
SUB_STEPS = 5                   # grid steps per tick of the current loop when saturated


class CoilDriver:
    """Amplifiers, coils and their heating in time; ``apply(B_cmd, dt)``
    returns the in-plane field the actual currents make at ``point`` (the
    interface of :class:`.coil.CoilLimits`).  Unsaturated, the PI loop and
    the coil are one linear system, run exactly; an amplifier at its
    voltage limit is run in ticks of the 20 kHz current loop (SUB_STEPS grid
    steps), the voltage held between ticks and the current following
    L di/dt = V - R(T) i exactly."""

    def __init__(self, coils: CoilSet, point=(0.0, 0.0, 0.0)):
        self.cs = coils
        self.point = np.asarray(point, dtype=float)
        self.A = coils.actuation(self.point)
        n = len(coils.coils)
        self.L = np.array([c.inductance_h for c in coils.coils])
        self.R0 = np.array([c.resistance_ohm for c in coils.coils])
        self.C = np.array([c.heat_capacity_j_per_k for c in coils.coils])
        self.Rth = np.array([c.thermal_resistance_k_per_w for c in coils.coils])
        w = 2 * math.pi * coils.bandwidth_hz
        self.kp, self.ki = w * self.L, w * self.R0
        self.i = np.zeros(n)
        self.i_set = np.zeros(n)
        self.integ = np.zeros(n)
        self.v = np.zeros(n)
        self.temp = np.full(n, coils.ambient_c)
        self.B = np.zeros(2)                    # the in-plane field made (CoilLimits' B)
        self.B3 = np.zeros(3)
        self.error_t = 0.0                      # wanted - made, at the last setpoint
        self.unreachable = 0                    # setpoints the coils could not make
        self.clamped = 0                        # (CoilLimits' counters, for diagnostics)
        self.slew_limited = 0
        self.voltage_limited = 0
        self.energy_j = 0.0
        self._pinv = None
        self._carry = 0.0                       # grid steps owed to the next call (< 1)
        self._full_limit = np.full(n, coils.i_max_a)
        self._R_cached = None
        self._powers: list = []
        self._multiples: dict = {}

    def set_point(self, x) -> None:
        """Where the field is made and felt (m, 3): the swimmer's head."""
        x = np.asarray(x, dtype=float).reshape(3)
        if not np.array_equal(x, self.point):
            self.point = x
            self.A = self.cs.actuation(x)
            self._pinv = None

    # ---- the limits of CoilLimits (the generator's b_max / slew): here the
    # coils' own limits act; kept so the generator can treat both alike
    def set(self, b_max_t: float, slew_t_per_s: float) -> None:
        pass

    def current_limit(self) -> np.ndarray:
        """I_max, derated linearly from t_warn_c to zero at t_max_c."""
        cs = self.cs
        if self.temp.max() <= cs.t_warn_c:
            return self._full_limit
        f = np.clip((cs.t_max_c - self.temp) / (cs.t_max_c - cs.t_warn_c), 0.0, 1.0)
        return cs.i_max_a * f

    @property
    def resistance(self) -> np.ndarray:
        return self.R0 * (1 + ALPHA_CU * (self.temp - 20.0))

    @property
    def power_w(self) -> float:
        return float(np.sum(self.i ** 2 * self.resistance))

    def setpoint(self, B_cmd, lim=None) -> None:
        """Currents for a wanted field at the point -- in-plane (Bx, By), z
        wanted zero, or in space (Bx, By, Bz): the least-power currents
        (pseudo-inverse) when they are within the limits (``lim``, default
        the present current limit), else the bounded least squares of the
        backward model."""
        b = np.asarray(B_cmd, dtype=float).reshape(-1)
        want = np.array([b[0], b[1], b[2] if b.size > 2 else 0.0])
        if lim is None:
            lim = self.current_limit()
        if self._pinv is None:
            self._pinv = np.linalg.pinv(self.A)
        i = self._pinv @ want
        if np.all(np.abs(i) <= lim):
            self.i_set = i
            self.error_t = float(np.linalg.norm(self.A @ i - want))
        else:
            r = self.cs.currents_for(want, self.point, i_max=lim)
            self.i_set = r["currents_a"]
            self.error_t = r["error_t"]
        if self.error_t > 1e-6:
            self.unreachable += 1

    def _base(self, R: np.ndarray):
        """(Phi, Gamma) of each coil's closed current loop over one grid step
        BASE_STEP_S, unsaturated: x = (i, z = integral of the error),
        x' = M x + g s with M = [[-(Kp + R)/L, Ki/L], [-1, 0]], g = [Kp/L, 1];
        x(h) = Phi x0 + Gamma s (from the matrix exponential of
        [[M, g], [0, 0]]).  Recomputed (with the cache of multiples) when R,
        which follows the temperature, has moved by more than 1e-4."""
        if self._R_cached is not None and np.all(np.abs(self._R_cached - R) <= 1e-4 * R):
            return
        from scipy.linalg import expm
        n = len(R)
        aug = np.zeros((n, 3, 3))
        aug[:, 0, 0] = -(self.kp + R) / self.L
        aug[:, 0, 1] = self.ki / self.L
        aug[:, 1, 0] = -1.0
        aug[:, 0, 2] = self.kp / self.L
        aug[:, 1, 2] = 1.0
        E = expm(aug * BASE_STEP_S)
        self._R_cached = R.copy()
        self._powers = [(E[:, :2, :2].copy(), E[:, :2, 2].copy())]   # 2^k grid steps
        self._multiples = {}

    @staticmethod
    def _compose(a, b):
        """The transition of a then b: Phi_b Phi_a, Phi_b Gamma_a + Gamma_b."""
        (Pa, Ga), (Pb, Gb) = a, b
        return np.einsum("kij,kjl->kil", Pb, Pa), np.einsum("kij,kj->ki", Pb, Ga) + Gb

    def _transition(self, n: int):
        """(Phi, Gamma) over n grid steps: exact (the loop is linear), from
        the binary powers of one step, the multiples that occur cached (a
        steady timer's intervals take a few values)."""
        got = self._multiples.get(n)
        if got is not None:
            return got
        while (1 << (len(self._powers) - 1)) < n:
            p = self._powers[-1]
            self._powers.append(self._compose(p, p))
        out = None
        k, m = 0, n
        while m:
            if m & 1:
                out = self._powers[k] if out is None else self._compose(out, self._powers[k])
            m >>= 1
            k += 1
        if len(self._multiples) >= 256:
            self._multiples.clear()
        self._multiples[n] = out
        return out

    def _advance(self, i, z, n: int, target):
        """(current, integral) of every coil after n grid steps towards target."""
        (P, G) = self._transition(n)
        return (P[:, 0, 0] * i + P[:, 0, 1] * z + G[:, 0] * target,
                P[:, 1, 0] * i + P[:, 1, 1] * z + G[:, 1] * target)

    def step(self, dt: float, lim=None) -> None:
        """Run the current loops and the coils for dt seconds, on a grid of
        BASE_STEP_S (the fraction of a step left over is carried to the next
        call, so the coils' time never drifts from the caller's): exactly,
        in two halves, while no amplifier saturates; where one does, in
        ticks of the loop rate with the voltage clipped to +-V_max until
        none does, and exactly from there on."""
        self._carry += dt / BASE_STEP_S
        n = int(math.floor(self._carry + 1e-6))
        self._carry -= n
        if n <= 0:
            return
        vmax = self.cs.v_max_v
        lim = self.current_limit() if lim is None else lim
        target = np.clip(self.i_set, -lim, lim)
        R = self.resistance
        self._base(R)
        i0, z0 = self.i, self.integ
        half = n // 2
        im, zm = self._advance(i0, z0, half, target) if half else (i0, z0)
        i1, z1 = self._advance(im, zm, n - half, target)
        kp, ki = self.kp, self.ki
        v1 = kp * (target - i1) + ki * z1
        vpeak = max(np.abs(kp * (target - i0) + ki * z0).max(),
                    np.abs(kp * (target - im) + ki * zm).max(), np.abs(v1).max())
        if vpeak <= vmax:
            self.i, self.integ, self.v = i1, z1, v1
            # Simpson's rule for the heat of the interval
            self._heat((i0 * i0 + 4 * im * im + i1 * i1) * (R / 6), n * BASE_STEP_S)
        else:
            self.voltage_limited += 1
            done = self._saturated(n, target, vmax)
            if done < n:
                self._base(self.resistance)
                i1, z1 = self._advance(self.i, self.integ, n - done, target)
                R = self.resistance
                self._heat((self.i ** 2 + i1 ** 2) / 2 * R, (n - done) * BASE_STEP_S)
                self.i, self.integ = i1, z1
                self.v = self.kp * (target - self.i) + self.ki * self.integ
        self.B3 = self.A @ self.i
        self.B = self.B3[:2].copy()

    def _saturated(self, n: int, target, vmax) -> int:
        """Ticks of the loop rate (each SUB_STEPS grid steps) with the voltage
        clipped, while any amplifier saturates; returns the grid steps done."""
        done = 0
        v = self.v
        while done < n:
            k = min(SUB_STEPS, n - done)
            h = k * BASE_STEP_S
            R = self.resistance
            e = target - self.i
            v = self.kp * e + self.ki * self.integ
            sat = np.abs(v) > vmax
            if done and not np.any(sat):
                break
            v = np.clip(v, -vmax, vmax)
            # anti-windup: integrate only where the amplifier is not saturated
            self.integ += np.where(sat, 0.0, e * h)
            a = np.exp(-h * R / self.L)
            iss = v / R
            self.i = iss + (self.i - iss) * a
            self._heat(self.i ** 2 * R, h)
            done += k
        self.v = v
        return done

    def _heat(self, p: np.ndarray, h: float) -> None:
        self.energy_j += float(p.sum()) * h
        self.temp += h * (p - (self.temp - self.cs.ambient_c) / self.Rth) / self.C

    def apply(self, B_cmd, dt: float) -> np.ndarray:
        """As CoilLimits.apply, causally: the coils run the dt since the
        last sample on the setpoint sent then (a DAQ holds each output
        sample), the field they make now is returned, and ``B_cmd`` becomes
        the setpoint of the next interval."""
        lim = self.current_limit()
        if dt > 0:
            self.step(dt, lim)
        else:
            self.B3 = self.A @ self.i
            self.B = self.B3[:2].copy()
        self.setpoint(B_cmd, lim)
        return self.B3[:np.size(B_cmd)].copy()

    def reset(self) -> None:
        self.i[:] = 0.0
        self.i_set[:] = 0.0
        self.integ[:] = 0.0
        self.B[:] = 0.0
        self.B3[:] = 0.0

    def status(self) -> dict:
        cs = self.cs
        hot = float(self.temp.max())
        return {"coil_set": cs.name, "currents_a": self.i.tolist(),
                "setpoints_a": self.i_set.tolist(), "temperatures_c": self.temp.tolist(),
                "max_temperature_c": hot, "power_w": self.power_w,
                "current_limit_a": float(self.current_limit().min()),
                "derating": hot > cs.t_warn_c, "error_t": self.error_t,
                "unreachable": self.unreachable, "voltage_limited": self.voltage_limited}


def frequency_response(coils: CoilSet, freqs, amplitude_t: float = 0.01, axis=(0.0, 1.0),
                       offset_t=(0.01, 0.0), periods: int = 6, samples: int = 64) -> list[dict]:
    """The rig's response: commanded B = offset + amplitude sin(w t) along
    ``axis`` (in-plane), produced B through :class:`CoilDriver`; amplitude
    ratio and phase (rad, negative = lag) of the produced field's first
    harmonic along ``axis`` over the last two periods."""
    out = []
    u = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    off = np.asarray(offset_t, dtype=float)
    for f in freqs:
        d = CoilDriver(coils)
        T = 1.0 / f
        dt = T / samples
        ts, ys = [], []
        for k in range(periods * samples):
            t = (k + 1) * dt
            B = d.apply(off + amplitude_t * math.sin(2 * math.pi * f * t) * u, dt)
            ts.append(t)
            ys.append(float((B - off) @ u))
        ts = np.array(ts[-2 * samples:])
        ys = np.array(ys[-2 * samples:])
        s = 2 * np.mean(ys * np.sin(2 * math.pi * f * ts))
        c = 2 * np.mean(ys * np.cos(2 * math.pi * f * ts))
        out.append({"frequency_hz": float(f), "ratio": float(math.hypot(s, c) / amplitude_t),
                    "phase_rad": float(math.atan2(c, s)), "voltage_limited": d.voltage_limited > 0,
                    "max_current_a": float(np.abs(d.i).max())})
    return out


# ----------------------------------------------------------------- the tool
def plots(coils: list, out: Path) -> dict:
    """frequency_response.png (commanded vs produced field, every coil set),
    reachable.png (the largest |B| in each direction of the swimming plane
    at the centre, and over the sphere of directions) and the numbers."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    freqs = np.geomspace(1.0, 2000.0, 28)
    summary = {}
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True)
    for k, s in enumerate(coils):
        fr = frequency_response(s, freqs, samples=128)
        at = {f: frequency_response(s, [f], samples=128)[0] for f in (8.0, 50.0)}
        summary[s.name] = {"response": fr, "at_8_hz": at[8.0], "at_50_hz": at[50.0]}
        a1.semilogx(freqs, [r["ratio"] for r in fr], "o-", ms=3, color=f"C{k}", label=s.name)
        a2.semilogx(freqs, np.degrees([r["phase_rad"] for r in fr]), "o-", ms=3, color=f"C{k}")
    for a in (a1, a2):
        for f in (8.0, 50.0):
            a.axvline(f, color="0.7", lw=0.8, ls=":")
    a1.set(ylabel="produced / commanded", title="the rig's frequency response: 10 mT on y over "
           "10 mT on x,\ncommands at 128 samples per period, each held (the flat -2.8 deg)")
    a1.legend(fontsize=8)
    a2.set(xlabel="frequency (Hz)", ylabel="phase (deg)")
    fig.tight_layout()
    fig.savefig(out / "frequency_response.png", dpi=120)
    plt.close(fig)
    fig = plt.figure(figsize=(10, 4.4))
    ax = fig.add_subplot(1, 2, 1, projection="polar")
    ang = np.linspace(0, 2 * np.pi, 73)
    for k, s in enumerate(coils):
        r = [s.reachable_magnitude([math.cos(a), math.sin(a), 0.0]) * 1e3 for a in ang]
        ax.plot(ang, r, color=f"C{k}", label=s.name)
        summary[s.name]["reach_in_plane_t"] = [min(r) * 1e-3, max(r) * 1e-3]
    ax.set_title("largest |B| in the swimming plane (mT)", fontsize=9)
    ax.legend(fontsize=8, loc="lower left")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    rng = np.random.default_rng(0)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    for k, s in enumerate(coils):
        r = np.array([s.reachable_magnitude(u) for u in d]) * 1e3
        p = d * r[:, None]
        ax3.scatter(p[:, 0], p[:, 1], p[:, 2], s=3, color=f"C{k}", label=s.name)
        summary[s.name]["reach_any_direction_t"] = [float(r.min()) * 1e-3, float(r.max()) * 1e-3]
    ax3.set(xlabel="Bx (mT)", ylabel="By (mT)", zlabel="Bz (mT)")
    ax3.set_title("reachable field at the centre, |I| <= I_max", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "reachable.png", dpi=120)
    plt.close(fig)
    return summary


def main(argv=None) -> int:
    """mml-coils [--coils helmholtz,emns8|FILE] [--out coils/]: the coil sets'
    field at the centre, the currents for the paper's field, their frequency
    response and reach (plots and summary.json)."""
    import argparse
    import sys
    ap = argparse.ArgumentParser(prog="mml-coils", description=main.__doc__.splitlines()[0])
    ap.add_argument("--coils", default="helmholtz,emns8",
                    help="comma list of presets or coil-set JSON files")
    ap.add_argument("--out", default="coils")
    ap.add_argument("--write-preset", metavar="NAME",
                    help="print a preset as a coil-set file (a template) and exit")
    a = ap.parse_args(argv)
    try:
        if a.write_preset:
            print(json.dumps(load_coilset(a.write_preset).to_dict(), indent=1))
            return 0
        sets = [load_coilset(c.strip()) for c in a.coils.split(",") if c.strip()]
        if not sets:
            raise ValueError("--coils: no coil set given")
        from mml_msgs_py.files import writable_dir
        writable_dir(a.out)
    except ValueError as exc:
        print(f"mml-coils: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    summary = plots(sets, out)
    for s in sets:
        r = s.currents_for([0.01, 0.01, 0.0])
        d = CoilDriver(s)
        for _ in range(200):
            d.apply([0.01, 0.01], 0.01)
        summary[s.name].update(currents_for_paper_field_a=r["currents_a"].tolist(),
                               power_for_paper_field_w=d.power_w,
                               coils=s.to_dict()["coils"], i_max_a=s.i_max_a, v_max_v=s.v_max_v)
        print(f"{s.name}: {len(s.coils)} coils, I_max {s.i_max_a:g} A, V_max {s.v_max_v:g} V; "
              f"(10, 10, 0) mT at the centre: currents "
              f"{np.array2string(r['currents_a'], precision=2)} A, {d.power_w:.1f} W; "
              f"in-plane reach {summary[s.name]['reach_in_plane_t'][0] * 1e3:.1f}-"
              f"{summary[s.name]['reach_in_plane_t'][1] * 1e3:.1f} mT")
        for f in ("at_8_hz", "at_50_hz"):
            x = summary[s.name][f]
            print(f"  {x['frequency_hz']:g} Hz: amplitude x{x['ratio']:.4f}, phase "
                  f"{math.degrees(x['phase_rad']):.2f} deg")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(out / "summary.json")
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
