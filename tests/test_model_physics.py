"""Physics of the core against analytic limits, an independent formulation and
the reference values of the issues (tolerances stated in each test)."""

import math

import numpy as np
import pytest

from mml_sim.fields import Constant, Oscillating
from mml_sim.model import ChainModel, LiteralEq10, SwimmerParams, integrate
from mml_sim.model.analysis import cycle_stats, run_periods
from mml_sim.model.params import central_joint, multilayer, table1, two_link
from mml_sim.model.rigid import rigid_resistance

F8 = Oscillating(0.01, 0.01, 8.0)


def headless(p: SwimmerParams) -> SwimmerParams:
    return SwimmerParams(p.lengths[1:], p.xi[1:], p.eta[1:], p.magnetization[1:], p.kappa[1:],
                         name="headless")


def random_chain(rng, n):
    return SwimmerParams(rng.uniform(2e-6, 20e-6, n), rng.uniform(1e-3, 0.05, n),
                         rng.uniform(1e-3, 0.05, n), rng.uniform(0, 1e-7, n),
                         rng.uniform(1e-14, 1e-12, n - 1))


@pytest.mark.parametrize("which", ["table1", "multilayer", "central", "headless", "random"])
def test_reduced_model_matches_literal_eq10(which):
    """The banded reduced model and the dense literal eq. 10 give the same
    velocities to 1e-12 relative at random shapes, positions and fields (measured:
    1e-14; both from the one drag law of model.forces)."""
    rng = np.random.default_rng(42)
    p = {"table1": table1(), "multilayer": multilayer(), "central": central_joint(),
         "headless": headless(table1()), "random": random_chain(rng, 7)}[which]
    m, lit = ChainModel(p), LiteralEq10(p)
    n = p.n_segments
    for _ in range(5):
        y = m.straight_state(*rng.uniform(-1e-4, 1e-4, 2), 0.0)
        y[2:] = rng.uniform(-1.5, 1.5, n)
        B = rng.uniform(-0.02, 0.02, 2)
        field = Constant(*B)
        v = m.fun(0.0, y, field)
        V = lit.fun(0.0, lit.from_reduced(y), field)
        v_lit = np.r_[V[0], V[n], V[2 * n:]]
        scale = np.abs(v_lit).max()
        assert np.max(np.abs(v - v_lit)) <= 1e-12 * scale
        # and the literal model's other segment velocities obey eq. 9
        th = y[2:]
        assert np.allclose(V[1:n], V[:n - 1] - p.lengths[:-1] * np.sin(th[:-1]) * V[2 * n:3 * n - 1],
                           rtol=0, atol=1e-8 * scale)


def test_no_field_straight_swimmer_stays_at_rest():
    m = ChainModel(table1())
    sol = integrate(m, Constant(0.0, 0.0), (0.0, 0.5))
    assert np.all(sol.y == sol.y[0])
    assert np.all(m.fun(0.0, m.straight_state(), Constant(0, 0)) == 0.0)


@pytest.mark.parametrize("rigid", [True, False])
def test_constant_field_aligns_at_the_drag_predicted_rate(rigid):
    """A straight swimmer at angle a0 to a constant field turns into it as
    tan(a/2) = tan(a0/2) exp(-k t), k = m B / (D_thth - D_thv D_vv^-1 D_vth),
    the rotational drag of the rigid body about its centre of resistance.
    Exact for rigid joints; the Table 1 tail bends a little (within 1%)."""
    p = table1()
    if rigid:
        p = p.replace(kappa=np.full(p.n_segments - 1, np.inf))
    m = ChainModel(p)
    B, a0 = 0.01, 0.5
    # the straight swimmer's rigid-body resistance about x_1 (SI), from the
    # drag law (test_forces checks it against the closed-form moments)
    D = rigid_resistance(p)
    k = np.sum(p.magnetization * p.lengths) * B / (D[2, 2] - D[1, 2] ** 2 / D[1, 1])
    y0 = m.straight_state(0, 0, a0)
    t = np.linspace(0, 3 / k, 31)
    sol = integrate(m, Constant(B, 0.0), (0, t[-1]), y0, t_eval=t, rtol=1e-9, atol=1e-12)
    expected = 2 * np.arctan(np.tan(a0 / 2) * np.exp(-k * t))
    mean_angle = m.segment_angles(sol.y)[:, 1:].mean(1)
    tol = 1e-6 if rigid else 1e-2
    assert np.max(np.abs(mean_angle - expected)) <= tol * a0


def test_table1_reference_values():
    """Two independent implementations: 0.814 um steady per cycle at 8 Hz,
    4.98 um in the first cycle, both at x_1 (docs/science.md); within 1%. Tail first."""
    cs = cycle_stats(ChainModel(table1()), F8)
    assert cs.steady == pytest.approx(0.814e-6, rel=0.01)
    assert cs.first_cycle == pytest.approx(4.98e-6, rel=0.01)
    assert cs.steady > 0                      # tail first: towards +x
    assert abs(cs.steady_y) < 1e-3 * cs.steady  # straight along x
    assert cs.spread < 1e-4 * cs.steady       # periods 7-10 are steady


def test_no_head_no_net_motion():
    """Without the head the tail is symmetric: no net displacement (scallop)."""
    with_head = cycle_stats(ChainModel(table1()), F8)
    without = cycle_stats(ChainModel(headless(table1())), F8)
    assert abs(without.steady) < 1e-4 * with_head.steady


def test_mirror_symmetry():
    """By -> -By mirrors the path about the x axis."""
    m = ChainModel(table1())
    T = F8.period
    t = np.linspace(0, 3 * T, 61)
    a = integrate(m, F8, (0, t[-1]), t_eval=t, rtol=1e-9)
    b = integrate(m, Oscillating(0.01, -0.01, 8.0), (0, t[-1]), t_eval=t, rtol=1e-9)
    L = m.params.total_length
    assert np.allclose(a.y[:, 0], b.y[:, 0], atol=1e-7 * L, rtol=0)
    assert np.allclose(a.y[:, 1], -b.y[:, 1], atol=1e-7 * L, rtol=0)
    assert np.allclose(a.y[:, 2:], -b.y[:, 2:], atol=1e-7, rtol=0)


def test_convergence_in_number_of_segments():
    """Twice the segments at the same total length: < 1% change at 8 Hz."""
    d10 = cycle_stats(ChainModel(table1(10)), F8).steady
    d20 = cycle_stats(ChainModel(table1(20)), F8).steady
    assert abs(d20 - d10) < 0.01 * abs(d10)


def test_first_cycle_is_mostly_recoil():
    """docs/science.md: in the first cycle the centroid moves slightly backwards
    while x_1 moves ~5 um forward; the head centre moves ~4.47 um."""
    m = ChainModel(table1())
    sol = run_periods(m, F8, 1, 0, rtol=1e-9)
    start = m.segment_starts(sol.y[0])
    end = m.segment_starts(sol.y[-1])
    l = m.params.lengths
    mids0 = start[:, 0] + l / 2 * np.cos(m.segment_angles(sol.y[0]))
    mids1 = end[:, 0] + l / 2 * np.cos(m.segment_angles(sol.y[-1]))
    centroid_dx = np.sum(l * (mids1 - mids0)) / l.sum()
    assert centroid_dx < 0
    head_dx = m.head_center(sol.y[-1])[0] - m.head_center(sol.y[0])[0]
    assert head_dx == pytest.approx(4.47e-6, rel=0.01)


def test_jacobian_matches_finite_differences():
    m = ChainModel(table1())
    rng = np.random.default_rng(1)
    y = m.straight_state()
    y[2:] = rng.uniform(-0.5, 0.5, m.n_state - 2)
    J = m.jac(0.01, y, F8)
    n = m.n_state
    Jfd = np.empty((n, n))
    for j in range(n):
        h = 1e-7 * (m.params.total_length if j < 2 else 1.0)
        e = np.zeros(n)
        e[j] = h
        Jfd[:, j] = (m.fun(0.01, y + e, F8) - m.fun(0.01, y - e, F8)) / (2 * h)
    assert np.allclose(J, Jfd, rtol=1e-5, atol=1e-6 * np.abs(J).max())


def test_rigid_joint_is_one_body():
    p = two_link()
    m = ChainModel(p)
    assert m.n_bodies == 2 and m.n_state == 4
    th = m.segment_angles(np.array([0, 0, 0.3, -0.2]))
    assert th.tolist() == [0.3, 0.3, -0.2]
    starts = m.segment_starts(np.array([0, 0, 0.3, -0.2]))
    assert np.allclose(starts[1], [10e-6 * math.cos(0.3), 10e-6 * math.sin(0.3)], rtol=1e-12, atol=0)
