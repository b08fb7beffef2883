"""Hydrodynamic interactions by regularised Stokeslets (issue 14, item 4):
the machinery against analytic results -- a sphere's 6 pi mu a, a slender
rod against slender-body theory -- convergence in the discretisation, and
the swimmer's resistance matrix."""

import math

import numpy as np
import pytest

from mml_sim.model import SwimmerParams
from mml_sim.model.hydro import (BLOB_RADIUS, StokesletSwimmer, rod_drag, sphere_drag,
                                 stokeslet_matrix)
from mml_sim.model.params import table1


def test_sphere_drag_tends_to_stokes():
    """n surface points: the drag approaches 6 pi mu a from below as n grows
    (regularisation error O(eps)), within 1.1 % at 800 points."""
    d = [sphere_drag(n, 1.0, 1.0) / (6 * math.pi) for n in (100, 200, 400, 800)]
    assert all(a < b < 1.0 for a, b in zip(d, d[1:]))
    assert d[-1] > 0.989


def test_a_slender_rod_is_slender_body_theory():
    """A line of regularised Stokeslets acts as a rod of radius
    a = 0.65 eps: with a fitted from the parallel drag, the perpendicular
    drag is slender-body theory's 4 pi mu / (ln(L/a) + 0.193) within 0.6 %
    at every length, and zeta_perp / zeta_par climbs towards 2 as
    ln(L/a) grows (its log correction)."""
    ratios = []
    for L in (50.0, 200.0, 800.0):
        zl, zp = rod_drag(L, 1.0, 1.0)
        a = L / math.exp(2 * math.pi / zl + 0.807)       # SBT, parallel: 2 pi mu / (ln(L/a) - 0.807)
        assert a == pytest.approx(BLOB_RADIUS, rel=0.06)
        assert zp == pytest.approx(4 * math.pi / (math.log(L / a) + 0.193), rel=6e-3)
        ratios.append(zp / zl)
        assert ratios[-1] == pytest.approx(2 * (math.log(L / a) - 0.807) /
                                           (math.log(L / a) + 0.193), rel=6e-3)
    assert ratios[0] < ratios[1] < ratios[2] < 2.0


def test_the_rod_converges_in_the_point_spacing():
    """Halving the spacing (eps = 1) halves the change of the drag (first
    order): 0.35 % from spacing 0.5 to 0.25."""
    z = [rod_drag(100.0, 1.0, 1.0, spacing=h) for h in (1.0, 0.5, 0.25)]
    d1 = abs(z[1][1] - z[0][1])
    d2 = abs(z[2][1] - z[1][1])
    assert 0.35 < d2 / d1 < 0.65 and d2 < 4e-3 * z[2][1]


def test_stokeslet_mobility_is_symmetric_positive():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(20, 3))
    S = stokeslet_matrix(X, 0.3, 1.0)
    assert np.allclose(S, S.T, atol=1e-14)
    assert np.linalg.eigvalsh(S).min() > 0


def test_the_swimmers_resistance():
    """R_HI = J^T S^-1 J is symmetric positive definite; for a rigid rod of
    ten segments it is the rod's own drag (the kinematics J are right).  The
    calibration is physics, the same at every discretisation: mu from
    slender-body theory for the whole tail (so a straight tail with all its
    interactions has the paper's perpendicular coefficient to within the
    theory's O(1) in the log, 7 %), the head a sphere with the paper's drag
    (6 pi mu R = zeta_head l_head) that stays inside the head's length."""
    from mml_sim.model.hydro import fluid_viscosity
    n, L = 10, 100e-6
    rod = SwimmerParams([L / n] * n, [6.2e-3] * n, [12.4e-3] * n, [0.0] * n,
                        [math.inf] * (n - 1))
    sw = StokesletSwimmer(rod, points_per_segment=8)
    R = sw.resistance(sw.model.straight_state())
    zl, zp = rod_drag(L, 0.5e-6 / BLOB_RADIUS, sw.mu, L / (8 * n))
    assert R[0, 0] / L == pytest.approx(zl, rel=1e-9) and R[1, 1] / L == pytest.approx(zp, rel=1e-9)
    assert sw.mu == pytest.approx(12.4e-3 * (math.log(L / 0.5e-6) + 0.5) / (4 * math.pi))
    assert R[1, 1] / L == pytest.approx(12.4e-3, rel=0.07)
    p = table1()
    full = StokesletSwimmer(p)
    y = full.model.straight_state()
    y[2:] = np.linspace(0.0, 0.4, y.size - 2)
    Rf = full.resistance(y)
    assert np.allclose(Rf, Rf.T, rtol=1e-8, atol=1e-8 * np.abs(Rf).max())
    assert np.linalg.eigvalsh(Rf).min() > 0
    for k in (4, 8, 16):
        s = StokesletSwimmer(p, points_per_segment=k, head_points=48 * k // 4)
        assert s.mu == full.mu == fluid_viscosity(p)
        assert s.head_radius == full.head_radius
    assert 6 * math.pi * full.mu * full.head_radius == pytest.approx(p.xi[0] * p.lengths[0])
    # the head's sphere ends before the joint: no head point reaches the tail
    head = full.local_pts[full.seg == 0]
    assert head[:, 0].max() < p.lengths[0] and head[:, 0].min() > 0
    # local mode: no coupling between the pieces -> a different (smaller) matrix
    Rl = StokesletSwimmer(p, local=True).resistance(y)
    assert not np.allclose(Rl, Rf)


# a coarse discretisation: the machinery, not the converged numbers (those
# are in the report, reproduce/hydro.json)
COARSE = dict(points_per_segment=2, head_points=24)


def test_coupled_swimmers_far_apart_move_as_alone_and_close_ones_do_not():
    """Two swimmers in one Stokes flow: 5 mm apart each moves as alone
    (the coupling decays with distance: its head velocity within 1e-4), 20 um
    apart (side by side, the same shape) it changes by more than 1 %; the
    group's resistance is symmetric positive definite."""
    from mml_sim.model.hydro import StokesletGroup
    p = table1()
    a, b = StokesletSwimmer(p, **COARSE), StokesletSwimmer(p, **COARSE)
    B = (lambda t: np.array([0.01, 0.008]))
    ya = a.straight_state()
    ya[2:] += 0.2 * np.sin(np.arange(a.n_bodies))           # a bent shape: it moves
    alone = a.fun(0.0, ya, B)
    for gap, near in ((5e-3, False), (20e-6, True)):
        yb = ya.copy()
        yb[1] += gap
        g = StokesletGroup([a, b])
        v = g.split(g.fun(0.0, np.r_[ya, yb], B))
        rel = np.abs(v[0][:2] - alone[:2]).max() / np.abs(alone[:2]).max()
        assert (rel > 1e-2) if near else (rel < 1e-4)
    R = g.resistance(np.r_[ya, yb])
    assert np.allclose(R, R.T, rtol=0, atol=1e-9 * np.abs(R).max())
    assert np.all(np.linalg.eigvalsh((R + R.T) / 2) > 0)
    with pytest.raises(ValueError, match="viscosity"):
        StokesletGroup([a, StokesletSwimmer(p, mu=2 * a.mu, **COARSE)])


def test_the_dense_model_runs_on_the_shared_integrator_and_analysis():
    """integrate / cycle_stats take a StokesletSwimmer (scipy's Radau on its
    dense resistance): the drift per cycle equals a direct solve_ivp run of
    the same equations (1e-4), and the RFT-only options are refused."""
    from mml_sim import fields
    from mml_sim.model import integrate
    from mml_sim.model.analysis import cycle_stats
    from mml_sim.model.hydro import steady_drift
    w = fields.Oscillating(0.01, 0.01, 8.0)
    sw = StokesletSwimmer(table1(), **COARSE)
    cs = cycle_stats(sw, w, 2, 1, rtol=1e-6, atol=1e-8)
    ref = steady_drift(sw, w, periods=2, steady=1, rtol=1e-7)
    assert cs.steady == pytest.approx(ref, rel=1e-4)
    with pytest.raises(ValueError, match="dense"):
        integrate(sw, w, (0, 0.1), method="ros34pw2")


def test_a_deadline_does_not_change_the_dense_steps():
    """The node cuts a stretch wherever its wall-clock budget ends; the dense
    core goes on with the same solver, so the states are those of one
    uncut call, bit for bit (the result does not depend on the CPU load)."""
    from mml_sim.model.integrate import Stepper
    sw = StokesletSwimmer(table1(), **COARSE)
    B = np.array([0.01, 0.005])
    one = Stepper(sw, rtol=1e-4)
    one.advance_to(0.01, B)
    cut = Stepper(sw, rtol=1e-4)
    cut.advance_to(0.01, B, deadline=0.0)             # returns after one step
    calls = 1
    while cut.t < 0.01:
        cut.advance_to(0.01, B, jump=False, deadline=0.0)
        calls += 1
    assert calls > 2 and np.array_equal(one.y, cut.y)


def test_an_isolated_segments_anisotropy_is_what_the_docs_say():
    """docs/guide.md and the report: zeta_perp / zeta_par of one 10 um
    segment is 1.36 at the study's 8 points and 1.40 converged (not ~1.5)."""
    from mml_sim.studies.hydro_study import _ratio
    assert _ratio(8) == pytest.approx(1.36, abs=0.005)
    assert _ratio(32) == pytest.approx(1.40, abs=0.005)
    assert abs(_ratio(32) - _ratio(16)) < 2e-3


def test_the_default_discretisation_is_within_its_stated_error():
    """The model's default (8 points per tail segment, 96 on the head) states
    its error against the converged drift (hydro.STATED_ERROR, from the
    convergence study in the report); Table 1's drift at 8 and at 16 points
    per segment must differ by less than it (measured 1.8 %).  Four periods
    at rtol 1e-4, the last one measured: the cycle is steady by then (the
    drift within 0.05 % of the long run's at both discretisations), while
    the second period is still 15 % off."""
    from mml_sim import fields
    from mml_sim.model.hydro import DEFAULT_POINTS, STATED_ERROR, steady_drift
    w = fields.Oscillating(0.01, 0.01, 8.0)
    p = table1()
    d8 = steady_drift(StokesletSwimmer(p, points_per_segment=DEFAULT_POINTS), w, periods=4,
                      steady=1, rtol=1e-4)
    d16 = steady_drift(StokesletSwimmer(p, points_per_segment=2 * DEFAULT_POINTS), w,
                       periods=4, steady=1, rtol=1e-4)
    assert abs(d8 - d16) <= STATED_ERROR[DEFAULT_POINTS] * abs(d16), (d8, d16)
    assert STATED_ERROR[4] > STATED_ERROR[DEFAULT_POINTS]


def test_the_stokeslet_matrix_is_the_blake_tensor():
    """stokeslet_matrix writes model.blake.stokeslet's tensor straight into
    the (3P, 3P) layout: the same matrix to rounding."""
    from mml_sim.model.blake import stokeslet
    rng = np.random.default_rng(3)
    X = rng.normal(size=(40, 3)) * 1e-5
    e = rng.uniform(1e-7, 3e-7, 40)
    G = stokeslet(X, X, (e[:, None] + e[None, :]) / 2)
    ref = G.transpose(0, 2, 1, 3).reshape(120, 120) / (8 * math.pi * 5e-3)
    S = stokeslet_matrix(X, e, 5e-3)
    assert np.abs(S - ref).max() <= 1e-14 * np.abs(ref).max()


def test_the_compiled_stokeslet_matrix_is_the_numpy_one():
    """The kernel's build of the mobility (what the swimmers use) against
    its numpy reference: the same numbers, exactly symmetric, into a given
    buffer too; bad buffers are refused before anything is written."""
    from mml_sim.model.compiled import kernel
    from mml_sim.model.hydro import stokeslet_matrix_numpy
    assert kernel is not None
    rng = np.random.default_rng(4)
    X = rng.normal(size=(60, 3)) * 1e-5
    e = rng.uniform(1e-7, 3e-7, 60)
    ref = stokeslet_matrix_numpy(X, e, 2e-3)
    S = stokeslet_matrix(X, e, 2e-3)
    assert np.abs(S - ref).max() <= 1e-15 * np.abs(ref).max()
    assert np.array_equal(S, S.T)
    out = np.full((180, 180), 7.0)
    assert stokeslet_matrix(X, e, 2e-3, out=out) is out and np.array_equal(out, S)
    fo = np.full((180, 180), 7.0, order="F")
    assert stokeslet_matrix(X, e, 2e-3, out=fo) is fo and np.array_equal(fo, S)
    for bad in ((X, e[:-1], 2e-3, np.empty((180, 180))), (X, e, 2e-3, np.empty((179, 180))),
                (X, e, -1.0, out)):
        with pytest.raises(ValueError):
            kernel.stokeslet_matrix(*bad)
    assert np.array_equal(out, S)


def test_the_frozen_resistance_jacobian_keeps_the_result():
    """The dense core's Newton iteration with the resistance frozen
    (StokesletSwimmer.newton_jacobian) against scipy's finite-difference
    Jacobian: the same trajectory within the tolerance, in fewer
    evaluations of the model."""
    from mml_sim.fields import Oscillating
    from mml_sim.model import integrate
    f = Oscillating(0.01, 0.01, 8.0)
    sw = StokesletSwimmer(table1(), points_per_segment=2, head_points=24)
    out = []
    for frozen in (True, False):
        if not frozen:
            sw.newton_jacobian = None          # (the core then takes scipy's)
        sw.nfev = 0
        sol = integrate(sw, f, (0.0, f.period), rtol=1e-6, atol=1e-8)
        out.append((sol.y[-1], sw.nfev))
    (ya, na), (yb, nb) = out
    assert np.abs(ya[:2] - yb[:2]).max() < 1e-6 * 100e-6 * 10      # m
    assert np.abs(ya[2:] - yb[2:]).max() < 1e-5                    # rad
    assert na < nb


def test_a_coupled_group_has_the_frozen_resistance_jacobian_too():
    """StokesletGroup.newton_jacobian: for one swimmer it is the swimmer's
    (to rounding); for two coupled swimmers the dense core with it ends
    where scipy's finite differences end, in fewer evaluations."""
    from mml_sim.fields import Oscillating
    from mml_sim.model import integrate
    from mml_sim.model.hydro import StokesletGroup
    f = Oscillating(0.01, 0.01, 8.0)
    one = StokesletSwimmer(table1(), points_per_segment=2, head_points=24)
    g1 = StokesletGroup([one])
    yi = one.to_internal(one.straight_state()) + 0.05 * np.r_[0.0, 0.0, np.sin(
        np.arange(one.n_state - 2))]
    a, b = one.newton_jacobian(0.01, yi, f), g1.newton_jacobian(0.01, yi, f)
    assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()
    mu = one.mu
    two = [StokesletSwimmer(table1(), points_per_segment=2, head_points=24, mu=mu)
           for _ in range(2)]
    out = []
    for frozen in (True, False):
        g = StokesletGroup(two)
        if not frozen:
            g.newton_jacobian = None           # (the core then takes scipy's)
        g.nfev = 0
        y0 = g.straight_state([(0.0, 0.0), (0.0, 40e-6)])
        sol = integrate(g, f, (0.0, f.period / 2), y0=y0, rtol=1e-6, atol=1e-8)
        out.append((sol.y[-1], g.nfev))
    (ya, na), (yb, nb) = out
    pos = np.r_[0, 1, two[0].n_state, two[0].n_state + 1]
    assert np.abs(ya[pos] - yb[pos]).max() < 1e-6 * 100e-6 * 10     # m
    assert na < nb


def test_a_mirrored_head_lattice_is_solved_as_its_symmetric_half():
    """StokesletSwimmer(mirror=True): the head's points symmetric about the
    swimming plane; the resistance from the symmetric half-system equals
    the full system's (1e-12), for one swimmer, a local model and a coupled
    group; the drift moves from the Fibonacci lattice's by far less than
    the discretisation's stated error; an asymmetric set is refused."""
    from mml_sim.fields import Oscillating
    from mml_sim.model.blake import sphere_points
    from mml_sim.model.hydro import StokesletGroup, _mirror_rows, _resistance
    pts = sphere_points(24, 2.0, mirror=True)
    assert np.allclose(np.linalg.norm(pts, axis=1), 2.0)
    assert np.array_equal(pts[12:], pts[:12] * [1, 1, -1])
    with pytest.raises(ValueError, match="even"):
        sphere_points(25, mirror=True)
    p = table1()
    for sw in (StokesletSwimmer(p, points_per_segment=4, head_points=48, mirror=True),
               StokesletSwimmer(p, points_per_segment=4, head_points=48, mirror=True,
                                local=True)):
        y = sw.straight_state() + np.r_[0.0, 0.0, 0.2 * np.sin(np.arange(sw.n_state - 2))]
        X, J = sw._geometry(y)
        full = _resistance(X, J, sw.eps, sw.mu, sw.seg if sw.local else None)
        assert np.abs(sw.resistance(y) - full).max() <= 1e-12 * np.abs(full).max()
    a = StokesletSwimmer(p, points_per_segment=4, head_points=48, mirror=True)
    b = StokesletSwimmer(p, points_per_segment=4, head_points=48, mirror=True, mu=a.mu)
    g = StokesletGroup([a, b])
    Y = g.straight_state([(0.0, 0.0), (10e-6, 40e-6)])
    parts = [s._geometry(y) for s, y in zip(g.swimmers, g.split(Y))]
    X = np.vstack([q[0] for q in parts])
    import scipy.linalg
    Jg = scipy.linalg.block_diag(*[q[1] for q in parts])
    full = _resistance(X, Jg, np.concatenate([a.eps, b.eps]), a.mu)
    assert np.abs(g.resistance(Y) - full).max() <= 1e-12 * np.abs(full).max()
    with pytest.raises(ValueError, match="mirror"):
        _mirror_rows(np.array([0.0, 1.0, -0.5]), np.array([[1, 2]]))
    # the lattice is a discretisation choice: the drift moves by < 1 %
    # (the stated error at 8 points per segment is 5 %)
    from mml_sim.model import integrate
    f = Oscillating(0.01, 0.01, 8.0)
    fib = StokesletSwimmer(p, points_per_segment=4, head_points=48)
    xs = [integrate(sw, f, (0.0, 0.25), rtol=1e-4, atol=1e-6).y[-1, 0] for sw in (fib, a)]
    assert abs(xs[1] - xs[0]) < 0.01 * abs(xs[0])
