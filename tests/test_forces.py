"""One definition of the forces (issue 14, item 1): every form of the drag
the model uses -- the banded Newton-Euler matrix, its shape derivative, the
batched residual, the compiled kernel's constants, the literal eq. 10 --
comes from the drag law's density (mml_sim.model.forces).  Checked against
the closed-form moments of eqs. 3-5 (written here once, as the independent
reference), against a dense virtual-work resistance built point by point
from the same density (independent of the chain's mechanics), and with a
drag whose body-frame matrix couples tangential and normal motion, which
the old hand-written forms could not express."""

import math

import numpy as np
import pytest

from mml_sim import fields
from mml_sim.model import ChainModel, LiteralEq10, SwimmerParams, integrate
from mml_sim.model.forces import (GAUSS_NODES, GAUSS_WEIGHTS, RFT, Drag, SideWall,
                                  body_resistance, magnetic_torque, spring_torques)
from mml_sim.model.rigid import rigid_resistance
from mml_sim.model.params import central_joint, table1, two_link
from mml_sim.model.radau import RadauCore

F8 = fields.Oscillating(0.01, 0.01, 8.0)


class Skewed(Drag):
    """A made-up anisotropic drag whose principal axes are turned by phi
    from the segment's axis (a chiral or ribbed filament): the body-frame
    matrix has tangential-normal couplings (D_en, D_ew) that RFT lacks."""

    name = "skewed"

    def __init__(self, params, phi=0.3):
        self.rft, self.phi = RFT(params), phi

    def tensor(self, seg, X, e):
        c, s = math.cos(self.phi), math.sin(self.phi)
        e2 = np.stack([c * e[..., 0] - s * e[..., 1], s * e[..., 0] + c * e[..., 1]], -1)
        return self.rft.tensor(seg, X, e2)


def _closed_form(p):
    """Eqs. 3-5 integrated by hand, body by body: m0x = sum xi l,
    m0n = sum eta l, m1n = sum eta (b^2 - a^2)/2, m2n = sum eta (b^3 - a^3)/3
    over each body's segments [a, b] from its first end."""
    m = ChainModel(p)
    out = np.zeros((m.n_bodies, 4))
    a = m.segment_offset
    b = a + p.lengths
    for i, body in enumerate(m.body_of_segment):
        out[body] += [p.xi[i] * p.lengths[i], p.eta[i] * p.lengths[i],
                      p.eta[i] * (b[i] ** 2 - a[i] ** 2) / 2, p.eta[i] * (b[i] ** 3 - a[i] ** 3) / 3]
    return out


@pytest.mark.parametrize("params", [table1(), central_joint(), two_link()],
                         ids=["table1", "central_joint", "two_link"])
def test_rft_body_resistance_is_the_closed_form(params):
    """The quadrature of eq. 4's density gives eqs. 3-5's moments (exact:
    the integrands are polynomials of degree 2), rigid joints merged."""
    m = ChainModel(params)
    D = body_resistance(m, m.drag)
    ref = _closed_form(params)
    got = np.stack([D[:, 0, 0], D[:, 1, 1], D[:, 1, 2], D[:, 2, 2]], 1)
    assert np.allclose(got, ref, rtol=1e-13, atol=0)
    # RFT has no tangential-normal coupling, and the matrices are symmetric
    assert np.all(D[:, 0, 1] == 0) and np.all(D[:, 0, 2] == 0)
    assert np.allclose(D, np.swapaxes(D, 1, 2), rtol=0, atol=0)


def _dense_resistance(m, drag, y):
    """R(q) (SI) by virtual work point by point: R = sum_p w_p J_p^T K_p J_p,
    J_p the velocity of quadrature point p per generalised velocity."""
    p = m.params
    th = m.segment_angles(y)
    starts = m.segment_starts(y)
    n = m.n_state
    R = np.zeros((n, n))
    for i in range(p.n_segments):
        e = np.array([math.cos(th[i]), math.sin(th[i])])
        for g, wg in zip(GAUSS_NODES, GAUSS_WEIGHTS):
            s = g * p.lengths[i]
            X = starts[i] + s * e
            J = np.zeros((2, n))
            J[:, :2] = np.eye(2)
            for j in range(i):
                nj = np.array([-math.sin(th[j]), math.cos(th[j])])
                J[:, 2 + m.body_of_segment[j]] += p.lengths[j] * nj
            J[:, 2 + m.body_of_segment[i]] += s * np.array([-e[1], e[0]])
            K = drag.tensor(np.array(i), X, e)
            R += wg * p.lengths[i] * J.T @ K @ J
    return R


def _bent_state(m, seed=0, y0=0.0):
    rng = np.random.default_rng(seed)
    y = m.straight_state(3e-6, y0)
    y[2:] += 0.4 * rng.standard_normal(m.n_bodies)
    return y


def _drags(p):
    return {"rft": RFT(p), "skewed": Skewed(p), "side_wall": SideWall(p, wall_y_m=-40e-6)}


@pytest.mark.parametrize("name", ["rft", "skewed", "side_wall"])
@pytest.mark.parametrize("params", [table1(), central_joint()], ids=["table1", "central_joint"])
def test_the_chain_solves_the_virtual_work_resistance(params, name):
    """The banded Newton-Euler solve and the batched residual, both derived
    from the body-frame matrices, equal the dense virtual-work resistance
    built independently from the same density (1e-11)."""
    drag = _drags(params)[name]
    m = ChainModel(params, drag=drag)
    y = _bent_state(m)
    R = _dense_resistance(m, drag, y)
    assert np.allclose(R, R.T, rtol=0, atol=1e-12 * np.abs(R).max())
    assert np.all(np.linalg.eigvalsh(R) > 0)
    B = np.array([0.01, -0.004])
    v = m.fun(0.0, y, lambda t: B)
    tq = m.torques(m.to_internal(y), B) * m.units.torque
    dense = np.linalg.solve(R, np.r_[0.0, 0.0, tq])
    assert np.abs(v - dense).max() < 1e-11 * np.abs(dense).max()
    # the residual's resistance product (internal units) is the same matrix
    u = m.units
    yi = m.to_internal(y)
    Ri = np.column_stack([m.resistance_apply(yi, e) for e in np.eye(m.n_state)])
    scale = np.r_[u.Z * u.L, u.Z * u.L, np.full(m.n_bodies, u.Z * u.L ** 2)]
    R_si = Ri * scale[:, None] * scale[None, :] / (u.Z * u.L)
    assert np.abs(R_si - R).max() < 1e-11 * np.abs(R).max()
    # and the residual vanishes at the velocity
    r = m.residual(yi[None], m.to_internal(v)[None], B[None])
    assert np.abs(r).max() < 1e-10 * np.abs(Ri).max() * np.abs(m.to_internal(v)).max()


def test_a_coupled_drag_runs_compiled_and_the_kernel_agrees():
    """A drag with tangential-normal coupling takes the compiled kernel (its
    body-frame matrices are constant); kernel and numpy reference give the
    same steps and states to rounding, and the drift differs from RFT's."""
    p = table1()
    m = ChainModel(p, drag=Skewed(p))
    runs = []
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        assert core.kernel == kernel
        y, _ = core.step_to(0.0, m.to_internal(m.straight_state()), 0.25, F8)
        runs.append((y, core.nsteps, core.nnewton))
    (yc, *nc), (yn, *nn) = runs
    assert nc == nn and np.abs(yc - yn).max() < 1e-9
    free = integrate(ChainModel(p), F8, (0, 0.25), rtol=1e-6).y[-1]
    assert abs(m.to_si(yc)[0] - free[0]) > 1e-7


def test_torque_jacobian_and_rate_are_the_laws_derivatives():
    """The complex-step Jacobian of forces.magnetic_torque is the analytic
    -m (sin By + cos Bx); the springs' matrix is their law applied to unit
    vectors; the rate term is the torque of dB/dt."""
    m = ChainModel(table1())
    yi = m.to_internal(_bent_state(m))
    th = yi[2:]
    B = np.array([0.01, 0.007])
    jd, jl, ju = m.torque_jacobian(yi, B)
    K = m._kmat
    assert np.allclose(jd, -m.mag * (np.sin(th) * B[1] + np.cos(th) * B[0]) + np.diag(K),
                       rtol=1e-14, atol=0)
    assert np.array_equal(jl, np.diag(K, -1)) and np.array_equal(ju, np.diag(K, 1))
    assert np.allclose(K @ th, spring_torques(m.kap, th), rtol=1e-14, atol=1e-14)
    dB = np.array([3.0, -2.0])
    assert np.allclose(m.torques_rate(yi, dB),
                       magnetic_torque(m.mag, np.cos(th), np.sin(th), dB[0], dB[1]), rtol=0, atol=0)


def test_literal_eq10_takes_its_coefficients_from_the_law_and_refuses_others():
    """Eq. 10's form has eqs. 4-5's structure: a coupled or a position-
    dependent drag is refused with a clear error."""
    p = table1()
    with pytest.raises(ValueError, match="coupling"):
        LiteralEq10(p, drag=Skewed(p))
    with pytest.raises(ValueError, match="position"):
        LiteralEq10(p, drag=SideWall(p, wall_y_m=-50e-6))
    with pytest.raises(ValueError, match="Drag"):
        ChainModel(p, drag="rft")


# ---------------------------------------------------------------- side wall
N, L_SEG = 10, 10e-6
M = 8e5 * 0.1e-6 * 1e-6
ZP, ZL = 12.4e-3, 6.2e-3
ROD_P = SwimmerParams([L_SEG] * N, [ZL] * N, [ZP] * N, [M] * N, [math.inf] * (N - 1), name="rod")


def _factors(d, a=0.5e-6, l=N * L_SEG):
    """The whole filament's (not a segment's) solved factors along its axis
    and towards the wall."""
    from mml_sim.model.blake import filament_wall_factors
    f_t, _, f_w = filament_wall_factors(l, a, d)
    return f_t, f_w


@pytest.mark.parametrize("d", [2e-6, 5e-6, 12e-6])
def test_a_rod_along_a_side_wall_in_a_gradient(d):
    """A rigid magnetic rod parallel to the wall at distance d: pulled along
    it (axial gradient) it moves at M g / (zeta_par f_t(d)); pushed towards
    it (transverse gradient, torques cancel) at M g / (zeta_perp f_w(d)),
    the straight filament's solved wall factors (to the table's
    interpolation, 1e-3)."""
    m = ChainModel(ROD_P, drag=SideWall(ROD_P, wall_y_m=-d))
    yi = m.to_internal(m.straight_state(-N * L_SEG / 2, 0.0, 0.0))
    f_t, f_w = _factors(d)
    g = 1.0
    ax = fields.LinearGradient(fields.Constant(0.01, 0.0), [[g, 0], [0, -g]])
    v = m.to_si(m.velocity_spatial(yi, ax, 0.0))
    assert v[0] == pytest.approx(M * g / (ZL * f_t), rel=1e-3)
    assert abs(v[1]) < 1e-12 * abs(v[0])
    tr = fields.LinearGradient(fields.Constant(0.01, 0.0), [[0, g], [g, 0]])
    v = m.to_si(m.velocity_spatial(yi, tr, 0.0))
    assert v[1] == pytest.approx(M * g / (ZP * f_w), rel=1e-3)
    assert f_w > f_t >= 1.0         # towards the wall is the stiffer direction


def test_far_from_a_side_wall_the_drag_is_rft():
    """Far from the wall the drag is RFT: the tail's factors within 1.5 %
    at 1 mm and exactly 1 beyond 1 cm; the head's sphere correction decays
    as 9/16 a/d (Faxen)."""
    p = table1()
    free = ChainModel(p)
    for d, tol_tail, tol_head in ((1e-3, 1.5e-2, 1e-2), (1.0, 0.0, 1e-5)):
        m = ChainModel(p, drag=SideWall(p, wall_y_m=-d))
        D = body_resistance(m, m.drag, m.straight_state())
        ref = body_resistance(free, free.drag)
        assert np.allclose(D[1:], ref[1:], rtol=tol_tail, atol=0)
        assert np.allclose(D[0], ref[0], rtol=tol_head, atol=0)


def test_touching_the_side_wall_is_an_error():
    p = table1()
    m = ChainModel(p, drag=SideWall(p, wall_y_m=-0.5e-6))
    with pytest.raises(ValueError, match="touches the wall"):
        m.fun(0.0, m.straight_state(), F8)
    with pytest.raises(ValueError, match="wall_y_m"):
        SideWall(p, wall_y_m=float("nan"))


def test_swimming_along_a_side_wall_both_methods_agree():
    """Table 1 swimming along a side wall 45 um from its axis (its tail tip
    sweeps +-35 um, so it comes within ~10 um): the Radau core (its Newton
    matrix freezes the wall's dependence on position; the compiled step)
    and ROS34PW2 agree on the state after 2 periods (1e-4 of the distance
    swum), and the wall moves the swimmer sideways measurably (0.094 um;
    > 0.05 um)."""
    p = table1()
    m = ChainModel(p, drag=SideWall(p, wall_y_m=-45e-6))
    assert m.position_dependent
    T = 2 / 8.0
    a = integrate(m, F8, (0, T), rtol=1e-6, atol=1e-10)
    b = integrate(m, F8, (0, T), rtol=1e-7, atol=1e-11, method="ros34pw2")
    assert a.success and b.success
    dist = abs(a.y[-1, 0] - a.y[0, 0])
    assert np.abs(a.y[-1, :2] - b.y[-1, :2]).max() < 1e-4 * dist
    free = integrate(ChainModel(p), F8, (0, T), rtol=1e-6, atol=1e-10)
    assert abs(a.y[-1, 1] - free.y[-1, 1]) > 0.05e-6
    assert RadauCore(m, 1e-6, 1e-8, np.inf, None).kernel


def test_pivot_offset_comes_from_the_drag_law():
    """The centre of resistance of the straight swimmer: for RFT the first
    moment of the normal drag over its total (the closed form), and a drag
    law moves it (a stiffer head pulls it forward)."""
    from mml_sim.model.rigid import pivot_offset
    p = table1()
    ref = _closed_form(p.replace(kappa=np.full(p.n_segments - 1, np.inf)))[0]
    assert pivot_offset(p) == pytest.approx(ref[2] / ref[1] - p.lengths[0] / 2, rel=1e-13)
    D = rigid_resistance(p)
    assert D.shape == (3, 3)
    heavy = p.replace(xi=p.xi * np.r_[3.0, np.ones(p.n_segments - 1)],
                      eta=p.eta * np.r_[3.0, np.ones(p.n_segments - 1)])
    assert pivot_offset(heavy) < pivot_offset(p)


@pytest.mark.parametrize("z", [0.02, 0.01 + 0.03j])
def test_the_complex_step_newton_matrix_is_exact_for_a_coupled_drag(z):
    """The shape derivative C0 is the complex step of the assembly itself,
    so it stays exact for any constant body-frame drag: (A0 + z C0) solves as
    the dense (I - z J)^-1 R^-1, J the complex-step Jacobian of the velocity."""
    p = table1()
    m = ChainModel(p, drag=Skewed(p))
    yi = m.to_internal(_bent_state(m, seed=3))
    B = np.array([0.01, 0.006])
    g, A0, C0 = m.newton_setup(yi, B)
    n = m.n_state
    J = m.jac(0.0, m.to_si(yi), lambda t: B)
    J[:2, :] /= m.units.L
    J[:, :2] *= m.units.L
    R = np.column_stack([m.resistance_apply(yi, e) for e in np.eye(n)])
    r = np.random.default_rng(1).standard_normal((1, n))
    x = m.solve_shifted(m.factor_shifted(A0, C0, [z]), r)[0]
    dense = np.linalg.solve(np.eye(n) - z * J, np.linalg.solve(R, r[0]))
    assert np.abs(x - dense).max() < 1e-9 * np.abs(dense).max()


def test_a_forcing_term_a_force_at_the_head():
    """forcing=[HeadForce(F)]: a rigid straight swimmer pulled along its axis
    translates at F / sum(xi l) without turning (1e-12); on a bent chain the
    velocity is the dense virtual-work solve with the head's Jacobian
    (1e-11); it runs on the compiled Radau step and agrees with ROS34PW2."""
    from mml_sim.model.forces import HeadForce
    p = table1()
    F = np.array([2e-12, 0.0])
    rigid = p.replace(kappa=np.full(p.n_segments - 1, np.inf))
    m = ChainModel(rigid, forcing=[HeadForce(F)])
    v = m.fun(0.0, m.straight_state(), lambda t: np.zeros(2))
    assert v[0] == pytest.approx(F[0] / np.sum(p.xi * p.lengths), rel=1e-12)
    assert abs(v[1]) < 1e-12 * v[0] and abs(v[2]) < 1e-9
    G = np.array([1e-12, -3e-12])
    m = ChainModel(p, forcing=[HeadForce(G)])
    y = _bent_state(m, seed=5)
    Bf = np.array([0.004, 0.01])
    R = _dense_resistance(m, m.drag, y)
    J = np.zeros((2, m.n_state))
    J[:, :2] = np.eye(2)
    J[:, 2] = p.lengths[0] / 2 * np.array([-math.sin(y[2]), math.cos(y[2])])
    tq = m.torques(m.to_internal(y), Bf) * m.units.torque
    dense = np.linalg.solve(R, J.T @ G + np.r_[0.0, 0.0, tq])
    assert np.abs(m.fun(0.0, y, lambda t: Bf) - dense).max() < 1e-11 * np.abs(dense).max()
    assert m.kernel_ok
    a = integrate(m, F8, (0, 0.25), rtol=1e-7, atol=1e-10)
    b = integrate(m, F8, (0, 0.25), rtol=1e-8, atol=1e-12, method="ros34pw2")
    free = integrate(ChainModel(p), F8, (0, 0.25), rtol=1e-7, atol=1e-10)
    assert np.abs(a.y[-1, :2] - b.y[-1, :2]).max() < 1e-4 * np.abs(a.y[-1, :2] - free.y[-1, :2]).max()
    with pytest.raises(ValueError, match="force_n"):
        HeadForce([1.0, float("nan")])
    with pytest.raises(ValueError, match="forcing"):
        ChainModel(p, forcing=["pull"])
