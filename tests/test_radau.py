"""Radau IIA on the banded swimmer: coefficients, the pieces it is built
from, its order, and agreement with the independent ROS34PW2 path."""

import numpy as np
import pytest

from mml_sim.fields import AbruptTurn, Oscillating, SampledHold
from mml_sim.model import ChainModel, SolverError, integrate
from mml_sim.model.analysis import run_periods
from mml_sim.model.params import central_joint, table1, two_link
from mml_sim.model.radau import RadauIIA, radau_iia

F8 = Oscillating(0.01, 0.01, 8.0)


@pytest.mark.parametrize("s", [1, 3, 5, 7])
def test_coefficients_satisfy_the_order_conditions(s):
    """B(2s-1): the weights integrate polynomials of degree 2s-2 exactly;
    C(s): every stage integrates degree s-1 exactly; c_s = 1 (stiffly accurate)."""
    M = radau_iia(s)
    for k in range(1, 2 * s):
        assert M.b @ M.c ** (k - 1) == pytest.approx(1.0 / k, abs=1e-12)
    for k in range(1, s + 1):
        assert np.allclose(M.A @ M.c ** (k - 1), M.c ** k / k, atol=1e-12)
    assert M.c[-1] == 1.0 and np.array_equal(M.b, M.A[-1])
    # the eigen-split reproduces A
    assert np.allclose(M.T @ np.diag(M.lam) @ M.Tinv, M.A, atol=1e-12)


def test_three_stages_are_radau5():
    """s = 3 gives the published RADAU5 constants (Hairer-Wanner): the real
    eigenvalue of A^-1 and the error-estimate weights on the stage increments."""
    M = radau_iia(3)
    r6 = np.sqrt(6.0)
    assert np.allclose(M.c, [(4 - r6) / 10, (4 + r6) / 10, 1.0], atol=1e-15)
    assert 1.0 / M.gamma0 == pytest.approx(3.637834252744496, rel=1e-13)
    dd = M.Ainv.T @ M.e / M.gamma0          # weights on Z_i = Q_i - q_0
    assert np.allclose(dd, [-(13 + 7 * r6) / 3, (-13 + 7 * r6) / 3, -1.0 / 3], rtol=1e-12)


def test_even_stage_counts_are_refused():
    with pytest.raises(ValueError, match="stages"):
        RadauIIA(4)
    m = ChainModel(table1())
    with pytest.raises(ValueError, match="stages"):
        integrate(m, F8, (0, 0.01), stages=2)
    with pytest.raises(ValueError, match="method"):
        integrate(m, F8, (0, 0.01), method="euler")
    with pytest.raises(ValueError, match="fixed_step"):
        integrate(m, F8, (0, 0.01), method="ros34pw2", fixed_step=1e-3)


def _bent(m, seed=3):
    rng = np.random.default_rng(seed)
    yi = m.to_internal(m.straight_state(2e-6, -1e-6))
    yi[2:] += 0.4 * rng.standard_normal(m.n_bodies)
    return yi


@pytest.mark.parametrize("params", [table1(), central_joint(), two_link()],
                         ids=["table1", "central_joint", "two_link"])
def test_residual_vanishes_at_the_velocity(params):
    """R(Q) K - f(Q) is zero when K is the velocity the banded solve gives,
    and equals the resistance product minus the torques otherwise."""
    m = ChainModel(params)
    rng = np.random.default_rng(0)
    Q = np.array([_bent(m, k) for k in range(3)])
    B = rng.uniform(-0.01, 0.01, (3, 2))
    V = np.array([m.velocity_internal(q, b) for q, b in zip(Q, B)])
    R_V = m.resistance_apply(Q, V)
    r = m.residual(Q, V, B)
    assert np.abs(r).max() < 1e-10 * np.abs(R_V).max()
    K = rng.standard_normal(Q.shape)
    tq = np.array([m.torques(q, b) for q, b in zip(Q, B)])
    expect = m.resistance_apply(Q, K)
    expect[:, 2:] -= tq
    assert np.allclose(m.residual(Q, K, B), expect, rtol=0, atol=1e-10 * np.abs(expect).max())


@pytest.mark.parametrize("z", [0.02, 0.01 + 0.03j])
def test_banded_newton_matrix_is_exact(z):
    """Solving (A0 + z C0) in the Newton-Euler form equals the dense reduced
    (I - z J)^-1 R^-1 with J the complex-step Jacobian of the velocity: the
    shape derivative of the drag is complete, not approximated."""
    m = ChainModel(table1())
    yi = _bent(m)
    B = np.array([0.01, 0.006])
    g, A0, C0 = m.newton_setup(yi, B)
    assert np.allclose(g, m.velocity_internal(yi, B), rtol=1e-13, atol=0)
    n = m.n_state
    J = m.jac(0.0, m.to_si(yi), lambda t: B)
    J[:2, :] /= m.units.L                   # back to internal units
    J[:, :2] *= m.units.L
    R = np.column_stack([m.resistance_apply(yi, e) for e in np.eye(n)])
    rng = np.random.default_rng(1)
    r = rng.standard_normal((1, n))
    fac = m.factor_shifted(A0, C0, [z])
    x = m.solve_shifted(fac, r)[0]
    dense = np.linalg.solve(np.eye(n) - z * J, np.linalg.solve(R, r[0]))
    assert np.abs(x - dense).max() < 1e-9 * np.abs(dense).max()


def test_radau_converges_faster_than_third_order():
    """Fixed steps on Table 1 at 8 Hz from the one-period state: halving h
    divides the error after one period by more than 2^3.5 (s = 3; its
    classical order is 5, and this stiff chain shows the stage-order
    reduction towards s + 1 = 4 that Radau IIA has on stiff problems)."""
    m = ChainModel(table1())
    y0 = run_periods(m, F8, 1, 0, rtol=1e-10).y[-1]
    T = F8.period
    ref = integrate(m, F8, (T, 2 * T), y0, rtol=1e-12, atol=1e-14).y[-1]
    errs = [np.abs(integrate(m, F8, (T, 2 * T), y0, rtol=1e-12, atol=1e-14, stages=3,
                             fixed_step=T / n).y[-1] - ref)[2:].max() for n in (32, 64, 128)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 3.5), rates


def test_radau_agrees_with_ros34pw2():
    """Two independent integrators of the same model at tight tolerances:
    the steady drift at 8 Hz to 3e-6 relative and the state after an
    abrupt turn and a sampled, held field (jumps every 2 ms) to 1e-7 of the
    body length."""
    m = ChainModel(table1())
    L = m.params.total_length
    a = run_periods(m, F8, 6, 0, rtol=1e-9)
    sol_r = integrate(m, F8, (0, 6 * F8.period), t_eval=a.t, breakpoints=a.t[1:-1],
                      rtol=1e-9, atol=1e-11, method="ros34pw2")
    dr = (a.y[-1, 0] - a.y[2, 0]) / 4
    dr_ros = (sol_r.y[-1, 0] - sol_r.y[2, 0]) / 4
    assert dr == pytest.approx(dr_ros, rel=3e-6)
    for w, t1 in [(AbruptTurn(T_max=0.5), 0.5), (SampledHold.sample(F8, 0, 0.05, 500.0), 0.05)]:
        y1 = integrate(m, w, (0, t1), rtol=1e-9, atol=1e-11).y[-1]
        y2 = integrate(m, w, (0, t1), rtol=1e-9, atol=1e-11, method="ros34pw2").y[-1]
        assert np.abs(y1[:2] - y2[:2]).max() < 1e-7 * L
        assert np.abs(y1[2:] - y2[2:]).max() < 1e-6


def test_dense_output_between_steps():
    """Reported times that are not step ends come from the collocation
    polynomial: within 1e-6 of the body length of the same times hit exactly."""
    m = ChainModel(table1())
    t = np.linspace(0, 2 * F8.period, 37)
    dense = integrate(m, F8, (0, t[-1]), t_eval=t, rtol=1e-7)
    exact = integrate(m, F8, (0, t[-1]), t_eval=t, breakpoints=t[1:-1], rtol=1e-10, atol=1e-12)
    L = m.params.total_length
    assert np.abs(dense.y[:, :2] - exact.y[:, :2]).max() < 1e-6 * L
    assert np.abs(dense.y[:, 2:] - exact.y[:, 2:]).max() < 1e-5


def test_fixed_step_failure_is_reported():
    """A fixed step far too long for the Newton iteration from a cold start
    raises SolverError instead of returning garbage."""
    m = ChainModel(table1())
    with pytest.raises(SolverError):
        integrate(m, F8, (0, F8.period), rtol=1e-12, fixed_step=F8.period / 2)
