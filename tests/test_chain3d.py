"""The swimmer in three dimensions (model.chain3d): the planar limit, frame
invariance, the springs' energy, and a rigid magnetic rod in a rotating
field (exact: synchronous below the step-out frequency, slipping above)."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mml_sim import fields
from mml_sim.model import ChainModel, SwimmerParams, integrate
from mml_sim.model.chain3d import Chain3D, planar_to_3d, ribbon_ratios, simulate3d
from mml_sim.model.forces import RFT, axis_tensor_3d, spring_torques_3d
from mml_sim.model.params import central_joint, multilayer, table1


@pytest.mark.parametrize("make", [table1, multilayer, central_joint])
def test_in_the_plane_the_3d_velocities_are_the_planar_models(make):
    """For planar states (bent at random) and a field in the plane, every
    body's angular velocity is along z and equals the planar model's
    dtheta/dt, and the head's velocity is the same, to rounding."""
    p = make()
    m2, m3 = ChainModel(p), Chain3D(p)
    rng = np.random.default_rng(7)
    for _ in range(5):
        y = m2.straight_state() + np.r_[rng.normal(0, 5e-6, 2), rng.normal(0, 0.4, m2.n_bodies)]
        B = rng.normal(0, 0.01, 2)
        f2 = m2.fun(0.0, y, lambda t: B)
        v = m3.velocities(planar_to_3d(m3, y), np.r_[B, 0.0])
        w = v[3:].reshape(-1, 3)
        assert v[2] == 0.0 and np.all(w[:, :2] == 0.0)
        assert np.allclose(v[:2], f2[:2], rtol=1e-12, atol=1e-12 * np.abs(f2[:2]).max())
        assert np.allclose(w[:, 2], f2[2:], rtol=1e-12, atol=1e-12 * np.abs(f2[2:]).max())


def test_the_3d_drag_and_springs_reduce_to_the_planar_laws():
    p = table1()
    e = np.array([[math.cos(0.3), math.sin(0.3), 0.0]])
    K3 = axis_tensor_3d(p.xi[1], p.eta[1], e)[0]
    K2 = RFT(p).tensor(1, np.zeros((1, 2)), e[:, :2])[0]
    assert np.allclose(K3[:2, :2], K2, rtol=1e-15) and K3[2, 2] == p.eta[1]
    Rp = Rotation.from_rotvec([0, 0, 0.2]).as_matrix()
    Rc = Rotation.from_rotvec([0, 0, 0.7]).as_matrix()
    tp, tc = spring_torques_3d(np.array([3.0, 5.0, 2.0]), Rp, Rc)
    assert np.allclose(tc, [0, 0, -2.0 * 0.5]) and np.allclose(tp, -tc)


def test_the_spring_torques_are_minus_the_energys_derivative():
    """For finite relative rotations in every direction (twist and both
    bends together), the torque on the child is minus the derivative of
    1/2 phi^T K phi in a small world-frame rotation of the child (central
    differences), and the parent's is its opposite."""
    k = np.array([1.4, 100.0, 1.0])

    def energy(Rp, Rc):
        phi = Rotation.from_matrix(Rp.T @ Rc).as_rotvec()
        return 0.5 * phi @ (k * phi)

    rng = np.random.default_rng(3)
    for _ in range(5):
        Rp = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
        Rc = Rotation.from_rotvec(rng.normal(0, 0.8, 3)).as_matrix() @ Rp
        tp, tc = spring_torques_3d(k, Rp, Rc)
        h = 1e-6
        grad = np.empty(3)
        for a in range(3):
            d = np.zeros(3)
            d[a] = h
            grad[a] = (energy(Rp, Rotation.from_rotvec(d).as_matrix() @ Rc)
                       - energy(Rp, Rotation.from_rotvec(-d).as_matrix() @ Rc)) / (2 * h)
        assert np.allclose(tc, -grad, rtol=1e-6, atol=1e-8 * np.abs(grad).max())
        assert np.allclose(tp, -tc, rtol=1e-14)


def test_the_3d_model_is_frame_invariant():
    """Rotating the swimmer (bent out of the plane, twisted) and the field
    together rotates its velocities: v(Q y, Q B) = Q v(y, B); and the drag
    is symmetric positive definite."""
    p = table1()
    m = Chain3D(p)
    rng = np.random.default_rng(11)
    q = Rotation.from_rotvec(rng.normal(0, 0.3, (m.n_bodies, 3))).as_quat().reshape(-1)
    y = np.r_[rng.normal(0, 1e-5, 3), q]
    B = rng.normal(0, 0.01, 3)
    Q = Rotation.from_rotvec([0.4, -1.1, 0.7])
    yq = np.r_[Q.apply(y[:3]), (Q * Rotation.from_quat(q.reshape(-1, 4))).as_quat().reshape(-1)]
    v, vq = m.velocities(y, B), m.velocities(yq, Q.apply(B))
    assert np.allclose(vq.reshape(-1, 3), Q.apply(v.reshape(-1, 3)), rtol=1e-10,
                       atol=1e-10 * np.abs(v).max())
    R = m.resistance(y)
    assert np.allclose(R, R.T, rtol=1e-12, atol=1e-12 * np.abs(R).max())
    assert np.linalg.eigvalsh(R).min() > 0


def test_the_ribbons_stiffness_ratios():
    """A w x t ribbon: out of the plane (w / t)^2 stiffer; twist
    G J_t / (E w t^3 / 12) with a thin strip's J_t; Table 1: 100 and 1.44."""
    bend, twist = ribbon_ratios(1e-6, 0.1e-6, 0.3)
    assert bend == pytest.approx(100.0)
    assert twist == pytest.approx(2 * (1 - 0.063) / 1.3)
    with pytest.raises(ValueError):
        ribbon_ratios(-1e-6, 1e-7)
    with pytest.raises(ValueError):
        Chain3D(table1(), bend_ratio=float("nan"))


def test_in_the_plane_the_3d_trajectory_is_the_planar_one():
    """Table 1 at 8 Hz from the straight start, half a period: the 3D model
    (scipy's Radau on quaternions) and the planar core (its own Radau IIA)
    end at the same place to 1e-9 of the displacement, and never leave the
    plane."""
    p = table1()
    m2, m3 = ChainModel(p), Chain3D(p)
    w = fields.Oscillating(0.01, 0.01, 8.0)
    T = 0.5 / 8.0
    s3 = simulate3d(m3, w, m3.straight_state(), (0.0, T), t_eval=[T], rtol=1e-10)
    s2 = integrate(m2, w, (0.0, T), t_eval=[T], rtol=1e-11, atol=1e-11)
    x2 = np.asarray(s2.y)[-1]
    assert s3.y[2, -1] == 0.0
    assert np.allclose(s3.y[:2, -1], x2[:2], rtol=0, atol=1e-9 * np.linalg.norm(x2[:2]))
    th3 = Rotation.from_quat(s3.y[3:, -1].reshape(-1, 4)).as_rotvec()
    assert np.allclose(th3[:, 2], x2[2:], rtol=0, atol=1e-9)


def _rod():
    l, M, eta = 10e-6, 8e5 * 0.1e-6 * 1e-6, 12.4e-3
    return SwimmerParams([l], [6.2e-3], [eta], [M], []), 12 * M / (eta * l * l)


@pytest.mark.parametrize("ratio", [0.5, 2.0])
def test_a_rigid_rod_in_a_field_rotating_out_of_the_plane(ratio):
    """A magnetic rod (moment M l along it, rotational drag eta l^3 / 12)
    in a field of magnitude B rotating in the x-z plane at w: below the
    step-out frequency w_c = M l B / (eta l^3 / 12) it turns with the field,
    lagging by asin(w / w_c); above it slips, once every
    2 pi / sqrt(w^2 - w_c^2).  Its centre stays put, it stays in the x-z
    plane."""
    p, per_tesla = _rod()
    B0 = 1e-3
    wc = per_tesla * B0
    om = ratio * wc
    m = Chain3D(p)
    field = fields.Conical(0.0, B0, om / (2 * math.pi), axis=(0.0, -1.0, 0.0))
    assert np.allclose(field(0.3 / om), B0 * np.array([math.cos(0.3), 0.0, math.sin(0.3)]))
    slip = 2 * math.pi / math.sqrt(om * om - wc * wc) if ratio > 1 else None
    t_end = 6 * slip if slip else 8 * 2 * math.pi / om
    tt = np.linspace(0.0, t_end, 1200)
    s = simulate3d(m, field, m.straight_state(), (0.0, t_end), t_eval=tt, rtol=1e-9)
    e = np.array([m.segment_axes(s.y[:, k])[0] for k in range(len(tt))])
    assert np.abs(e[:, 1]).max() < 1e-12
    c = np.array([m.head_center(s.y[:, k]) for k in range(len(tt))])
    assert np.abs(c - c[0]).max() < 1e-12 * p.lengths[0] * 1e3
    lag = om * tt - np.unwrap(np.arctan2(e[:, 2], e[:, 0]))
    if slip is None:
        assert lag[-1] == pytest.approx(math.asin(ratio), abs=1e-6)
    else:
        # the lag grows by 2 pi per slip: the times it passes pi/2 + 2 pi k
        k = np.arange(1, 5)
        times = np.interp(math.pi / 2 + 2 * math.pi * k, lag, tt)
        assert np.diff(times) == pytest.approx(np.full(3, slip), rel=1e-4)


def test_a_tilted_and_spun_start_returns_to_the_plane():
    """The paper's planar stroke (Table 1 at 8 Hz) from a straight start
    tilted 0.01 rad out of the plane and spun 0.01 rad about its axis: the
    field's constant Bx pulls the tail back into the plane and the ribbon's
    soft bending direction turns back into it: after one period every body's
    out-of-plane components are at least 20 times below the start's 0.01
    (alone, the tilt falls 30 times in the first period, the spin 1e4
    times)."""
    p = table1()
    m = Chain3D(p)
    w = fields.Oscillating(0.01, 0.01, 8.0)
    q = (Rotation.from_rotvec([0.0, -0.01, 0.0]) * Rotation.from_rotvec([0.01, 0.0, 0.0])).as_quat()
    y0 = np.r_[0.0, 0.0, 0.0, np.tile(q, m.n_bodies)]
    T = 1 / 8.0
    s = simulate3d(m, w, y0, (0.0, T), t_eval=[0.0, T], rtol=1e-8)

    def out_of_plane(y):
        R = Rotation.from_quat(y[3:].reshape(-1, 4)).as_matrix()
        return max(np.abs(R[:, 2, 0]).max(), np.abs(R[:, 2, 1]).max())

    assert out_of_plane(s.y[:, 0]) > 0.009
    assert out_of_plane(s.y[:, 1]) < 0.01 / 20


def test_a_conical_field():
    """B = B_axis n + B_rot (cos wt u + sin wt v): constant magnitude and
    angle to the axis, turning positively about n; bad axes refused."""
    c = fields.Conical(0.01, 0.02, 5.0, axis=(0.0, 3.0, 4.0))
    n = np.array([0.0, 0.6, 0.8])
    for t in np.linspace(0.0, 0.2, 7):
        B = c(t)
        assert np.linalg.norm(B) == pytest.approx(math.hypot(0.01, 0.02))
        assert B @ n == pytest.approx(0.01)
        dB = c.rate(t)
        assert np.cross(B, dB) @ n > 0
        assert np.allclose(dB, (c(t + 1e-7) - c(t - 1e-7)) / 2e-7, rtol=1e-6, atol=1e-9)
    assert c.cone_half_angle == pytest.approx(math.atan2(0.02, 0.01))
    for bad in ((0, 0, 0), (1, 2), (math.nan, 0, 1), "x"):
        with pytest.raises(ValueError):
            fields.Conical(axis=bad)


def test_the_floquet_multipliers_agree_with_a_direct_simulation():
    """The out-of-plane Floquet multipliers of the two-link swimmer's planar
    stroke at 8 Hz (its monodromy matrix, one period per column) lie inside
    the unit circle, and the largest is the decay per period of a direct
    simulation from a tilted start, to 1e-4 (measured: both 0.005951)."""
    from mml_sim.studies.floquet_study import decay_point, multipliers
    m = multipliers("two_link", 8.0, jobs=1)
    mu = np.abs(np.array(m["multipliers_re"]) + 1j * np.array(m["multipliers_im"]))
    assert len(mu) == 4 and mu.max() == m["largest"] < 1
    d = decay_point("two_link", 8.0)
    assert not d["bound"]
    assert d["largest"] == pytest.approx(m["largest"], rel=1e-4)
    assert d["previous"] == pytest.approx(d["largest"], rel=1e-4)


def test_the_out_of_plane_decay_is_the_alignment_with_the_mean_field():
    """At a high frequency (48 Hz: a small stroke, the swimmer nearly
    straight) the out-of-plane disturbance decays at the straight swimmer's
    rate of alignment with the field's mean, m Bx / zeta (analytic, RFT),
    to 1 % (measured 0.24 %): lambda = -f ln(multiplier)."""
    from mml_sim.studies.floquet_study import decay_point, rigid_rate
    d = decay_point("two_link", 48.0)
    assert not d["bound"] and d["largest"] == pytest.approx(d["previous"], rel=0.01)
    assert -48.0 * math.log(d["largest"]) == pytest.approx(rigid_rate("two_link"), rel=0.01)
    # the estimate itself: m = Ms t w L_tail, zeta from the segments' eta
    assert rigid_rate("table1") == pytest.approx(37.8, abs=0.05)
    assert rigid_rate("multilayer") == pytest.approx(rigid_rate("table1") / 2, rel=1e-9)


def test_a_conical_field_seen_from_the_turning_frame_and_in_a_mirror():
    """The two-link swimmer in a 45 degree conical field about x for half a
    period: integrated in the frame turning with the field (autonomous
    there) it ends where the lab-frame integration does, to 1e-9 of its
    length; the mirror image of the field (z -> -z: the same cone turning
    the other way, given as a cone about -x) drives it to the mirror image
    of that point (the swimmer is achiral)."""
    m = Chain3D(preset_two_link())
    T = 1 / 8.0
    runs = []
    for b_axis, axis, frame in ((0.01, (1, 0, 0), False), (0.01, (1, 0, 0), True),
                                (-0.01, (-1, 0, 0), True)):
        w = fields.Conical(b_axis, 0.01, 8.0, axis=axis)
        s = simulate3d(m, w, m.straight_state(), (0.0, T / 2), t_eval=[T / 2], rtol=1e-10,
                       frame_omega=(w.omega * w.n) if frame else None)
        runs.append(s.y[:3, -1])
    L = m.params.lengths.sum()
    lab, turning, mirror = runs
    w0, w1 = fields.Conical(0.01, 0.01, 8.0), fields.Conical(-0.01, 0.01, 8.0, axis=(-1, 0, 0))
    assert np.allclose(w1(0.01), w0(0.01) * np.array([1.0, 1.0, -1.0]))
    assert abs(lab[2]) > 1e-3 * L                    # it has left the plane
    assert np.allclose(turning, lab, rtol=0, atol=1e-9 * L)
    assert np.allclose(mirror, lab * np.array([1.0, 1.0, -1.0]), rtol=0, atol=1e-9 * L)


def preset_two_link():
    from mml_sim.model.params import two_link
    return two_link()


@pytest.mark.parametrize("wave", [fields.RotatingAxis(0.01, 0.01, 8.0, T_max=0.5),
                                  fields.AbruptTurn(0.01, 0.01, 8.0, T_max=1.0)],
                         ids=["circle", "turn"])
def test_in_the_plane_the_3d_model_steers_as_the_planar_one(wave):
    """The circle's and the turn's steered fields (eqs. 13-15, made fast:
    the axis turning in 0.5 s, the turn at 0.5 s): from the planar state at
    0.45 s, 0.1 s of the 3D model (through the turn) ends where the planar
    core does, to 1e-9 of the swimmer's length, in the plane."""
    p = table1()
    m2, m3 = ChainModel(p), Chain3D(p)
    t0, t1 = 0.45, 0.55
    s2 = integrate(m2, wave, (0.0, t1), t_eval=[t0, t1],
                   rtol=1e-11, atol=1e-11)
    y2 = np.asarray(s2.y)
    s3 = simulate3d(m3, wave, planar_to_3d(m3, y2[0]), (t0, t1), t_eval=[t1], rtol=1e-10)
    L = p.lengths.sum()
    assert s3.y[2, -1] == 0.0
    assert np.allclose(s3.y[:2, -1], y2[1, :2], rtol=0, atol=1e-9 * L)
    th = Rotation.from_quat(s3.y[3:, -1].reshape(-1, 4)).as_rotvec()[:, 2]
    assert np.abs(np.angle(np.exp(1j * (th - y2[1, 2:])))).max() < 1e-8   # modulo 2 pi


def test_the_frozen_resistance_jacobian_keeps_the_result():
    """scipy's core's Newton matrix (chain3d.newton_jacobian: the resistance
    frozen, the loads' and the quaternions' derivatives) is the full
    finite-difference Jacobian but for the resistance's slow change
    (< 1e-2 of it), and the trajectory is the one scipy's Radau takes with
    the full Jacobian, within the tolerance, in far fewer evaluations."""
    from scipy.integrate import solve_ivp
    from mml_sim.fields import Oscillating
    from mml_sim.model.chain3d import Chain3D, newton_jacobian, simulate3d
    m = Chain3D(table1())
    w = Oscillating(0.01, 0.01, 8.0)
    y0 = m.straight_state()
    m.nfev = 0
    a = simulate3d(m, w, y0, (0.0, 0.0625), rtol=1e-8, core="scipy")
    n_frozen = m.nfev
    y = a.y[:, -1]
    Jf, Jn = m.jac(0.05, y, w), newton_jacobian(m, 0.05, y, w)
    assert 0 < np.abs(Jf - Jn).max() < 1e-2 * np.abs(Jf).max()
    atol = np.r_[np.full(3, 1e-8 * float(m.params.lengths.sum())), np.full(4 * m.n_bodies, 1e-8)]
    m.nfev = 0
    b = solve_ivp(m.fun, (0.0, 0.0625), y0, method="Radau", rtol=1e-8, atol=atol,
                  args=(w, None), jac=m.jac)
    assert np.abs(a.y[:3, -1] - b.y[:3, -1]).max() < 1e-8 * float(m.params.lengths.sum())
    assert n_frozen < 0.6 * m.nfev


def _bent_state(m, rng):
    y = m.straight_state((1e-6, 2e-6, -3e-6), 0.3)
    y[3:] += 0.3 * rng.standard_normal(len(y) - 3)
    return y


@pytest.mark.parametrize("make", [table1, multilayer, central_joint])
def test_the_compiled_3d_velocities_and_jacobians_are_numpys(make):
    """_kernel.chain3d / chain3d_chart against the numpy references, at
    bent states out of the plane, in the lab and in a turning frame: the
    velocities to 1e-12, the finite-difference Jacobians to 1e-7 (their
    own rounding); the chart's coordinates round-trip."""
    from mml_sim.model.chain3d import newton_jacobian, newton_jacobian_numpy
    rng = np.random.default_rng(3)
    m = Chain3D(make())
    assert m.kernel
    field = lambda t: (3e-3, 5e-3, -2e-3)     # noqa: E731
    for frame in (None, np.array([0.3, -1.0, 20.0])):
        y = _bent_state(m, rng)
        a, b = m.fun(0.1, y, field, frame), m.fun_numpy(0.1, y, field, frame)
        assert np.abs(a - b).max() < 1e-12 * np.abs(b).max()
        Ja, Jb = newton_jacobian(m, 0.1, y, field, frame), newton_jacobian_numpy(m, 0.1, y,
                                                                               field, frame)
        assert np.abs(Ja - Jb).max() < 1e-7 * np.abs(Jb).max()
    ch = m.chart(y)
    z = ch.z0 + np.r_[0, 0, 0, 0.2 * rng.standard_normal(ch.z0.size - 3)]
    a, b = ch.rhs(0.0, z, field), ch.rhs_numpy(0.0, z, field)
    assert np.abs(a - b).max() < 1e-12 * np.abs(b).max()
    many = ch.rhs_many([0.0, 0.0], np.stack([z, ch.z0]), field)
    assert np.array_equal(many[0], a)
    Ja, Jb = ch.jacobian(0.0, z, field), ch.jacobian_numpy(0.0, z, field)
    assert np.abs(Ja - Jb).max() < 1e-7 * np.abs(Jb).max()
    assert np.abs(ch.coords(ch.states(z)) - z).max() < 1e-14
    with pytest.raises(ValueError):
        m.fun(0.0, y[:-1], field)


def test_the_chart_core_takes_the_planar_cores_steps():
    """Radau IIA in each step's body chart (simulate3d's default core)
    follows Table 1's stroke at 8 Hz in as few steps as the planar core
    (measured 6.8 per period at rtol 1e-4, drift within 9e-6; scipy's Radau on the quaternions
    takes ~125 at any tolerance, its Newton iteration failing on the
    turning stiff directions), with the planar core's drift to 1e-4."""
    from mml_sim.fields import Oscillating
    w = Oscillating(0.01, 0.01, 8.0)
    T, n = w.period, 10
    m2, m3 = ChainModel(table1()), Chain3D(table1())
    ref = integrate(m2, w, (0, n * T), t_eval=np.arange(n + 1) * T,
                    breakpoints=np.arange(1, n) * T, rtol=1e-10, atol=1e-12).y[:, 0]
    s = simulate3d(m3, w, m3.straight_state(), (0.0, n * T), t_eval=np.arange(n + 1) * T,
                   rtol=1e-4)
    assert s.nsteps < 12 * n
    drift, drift_ref = (s.y[0, -1] - s.y[0, -5]) / 4, (ref[-1] - ref[-5]) / 4
    assert drift == pytest.approx(drift_ref, rel=1e-4)
    assert np.abs(s.y[2]).max() < 1e-15            # in the plane
