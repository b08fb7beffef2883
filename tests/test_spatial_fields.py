"""Fields that vary in space (issue 14, item 2): each magnetic segment feels
the field at its midpoint and the gradient force grad(m . B); checked
against analytic cases.  The uniform path (the paper's) is untouched: its
tests elsewhere hold bit for bit."""

import math

import numpy as np
import pytest

from mml_sim import fields
from mml_sim.model import ChainModel, SwimmerParams
from mml_sim.model.integrate import integrate
from mml_sim.model.params import table1
from mml_sim.model.radau import RadauCore

N, L_SEG = 10, 10e-6
M = 8e5 * 0.1e-6 * 1e-6             # Table 1's M = Ms t w (A m)
ZP, ZL = 12.4e-3, 6.2e-3
ROD = ChainModel(SwimmerParams([L_SEG] * N, [ZL] * N, [ZP] * N, [M] * N, [math.inf] * (N - 1),
                               name="rod"))


def _speed(field, y0, axis, method=None):
    s = integrate(ROD, field, (0.0, 1.0), y0, rtol=1e-8, atol=1e-12, t_eval=[0.5, 1.0],
                  method=method)
    return (s.y[1, axis] - s.y[0, axis]) / 0.5, s


METHODS = ["ros34pw2", "radau"]     # the Rosenbrock-W core and Radau IIA's numpy attempt


@pytest.mark.parametrize("method", METHODS)
def test_a_rod_in_an_axial_gradient_translates_at_F_over_zeta_parallel(method):
    """B = (B0 + g x, -g y): on the rod along x, F = grad(m . B) = M L g
    along the rod, drag zeta_par L: v = M g / zeta_par (exact, no rotation)."""
    g = 1.0
    v, s = _speed(fields.LinearGradient(fields.Constant(0.01, 0.0), [[g, 0], [0, -g]]),
                  ROD.straight_state(-N * L_SEG / 2, 0.0, 0.0), 0, method)
    assert v == pytest.approx(M * g / ZL, rel=1e-10)
    assert abs(s.y[-1, 1]) < 1e-18 and abs(s.y[-1, 2]) < 1e-15


@pytest.mark.parametrize("method", METHODS)
def test_a_rod_in_a_transverse_gradient_translates_at_F_over_zeta_perp(method):
    """B = (B0 + g y, g x) (curl- and divergence-free): on the rod along x
    centred at the origin every segment is pushed along y by M l g, and the
    torques cancel: v = M g / zeta_perp."""
    g = 1.0
    v, s = _speed(fields.LinearGradient(fields.Constant(0.01, 0.0), [[0, g], [g, 0]]),
                  ROD.straight_state(-N * L_SEG / 2, 0.0, 0.0), 1, method)
    assert v == pytest.approx(M * g / ZP, rel=1e-10)
    assert abs(s.y[-1, 2]) < 1e-12


def test_uniform_field_has_no_force_and_the_same_path():
    """A zero gradient: no force, and the path of the uniform field on the
    same integrator to rounding."""
    m = ChainModel(table1())
    w = fields.Oscillating(0.01, 0.01, 8.0)
    lg = fields.LinearGradient(w, np.zeros((2, 2)))
    f, _ = m.spatial_forces(m.to_internal(m.straight_state()), lg, 0.0)
    assert np.all(f == 0.0)
    a = integrate(m, w, (0.0, 0.5), method="ros34pw2", rtol=1e-6)
    b = integrate(m, lg, (0.0, 0.5), method="ros34pw2", rtol=1e-6)
    assert np.abs(a.y[-1] - b.y[-1]).max() < 1e-13


def test_a_rotated_field_gives_the_rotated_path():
    """Rotate the field (its uniform part and its gradient, G -> R G R^T) and
    the start by phi: the swimmer's path is the rotated path."""
    m = ChainModel(table1())
    G = np.array([[2.0, 0.5], [0.5, -2.0]])
    phi = 0.7
    R = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    f0 = fields.LinearGradient(fields.Steered(lambda t: 0.0, 0.01, 0.01, 8.0), G)
    f1 = fields.LinearGradient(fields.Steered(lambda t: phi, 0.01, 0.01, 8.0), R @ G @ R.T)
    p0 = np.array([3e-6, -2e-6])
    y0 = m.straight_state(*p0, 0.0)
    y1 = m.straight_state(*(R @ p0), phi)
    te = np.linspace(0.0, 1.0, 9)
    a = integrate(m, f0, (0.0, 1.0), y0, rtol=1e-9, atol=1e-12, t_eval=te)
    b = integrate(m, f1, (0.0, 1.0), y1, rtol=1e-9, atol=1e-12, t_eval=te)
    np.testing.assert_allclose(b.y[:, :2], a.y[:, :2] @ R.T, atol=1e-12)
    np.testing.assert_allclose(b.y[:, 2:], a.y[:, 2:] + phi, atol=1e-7)
    # the gradient moved it: against the uniform field the path differs
    c = integrate(m, fields.Steered(lambda t: 0.0, 0.01, 0.01, 8.0), (0.0, 1.0), y0,
                  method="ros34pw2", rtol=1e-9, atol=1e-12, t_eval=te)
    assert np.abs(c.y[-1, :2] - a.y[-1, :2]).max() > 1e-8


def test_bad_spatial_fields_are_refused():
    w = fields.Constant(0.01, 0.0)
    with pytest.raises(ValueError, match="symmetric, traceless"):
        fields.LinearGradient(w, [[1.0, 0.0], [0.0, 1.0]])          # div B != 0
    with pytest.raises(ValueError, match="symmetric, traceless"):
        fields.LinearGradient(w, [[0.0, 1.0], [0.0, 0.0]])          # curl B != 0
    with pytest.raises(ValueError, match="uniform field"):
        integrate(ROD, fields.LinearGradient(w, np.zeros((2, 2))), (0, 0.1), method="radau",
                  kernel=True)


def test_radau_and_the_rosenbrock_core_agree_in_a_gradient():
    """The swimming stroke (eq. 11 at 8 Hz) in a strong gradient, from off
    the origin: Radau IIA (order 9, its numpy attempt with the spatial
    forces) against ROS34PW2 (order 3), two independent integrators of the
    same forces, both at tight tolerances; and the gradient matters here
    (the uniform field's path is far from both)."""
    m = ChainModel(table1())
    G = np.array([[20.0, 5.0], [5.0, -20.0]])             # T/m
    f = fields.LinearGradient(fields.Oscillating(0.01, 0.01, 8.0), G)
    y0 = m.straight_state(20e-6, -10e-6, 0.3)
    te = np.linspace(0.0, 0.25, 5)
    a = integrate(m, f, (0.0, 0.25), y0, method="radau", rtol=1e-9, atol=1e-12, t_eval=te)
    b = integrate(m, f, (0.0, 0.25), y0, method="ros34pw2", rtol=1e-9, atol=1e-12, t_eval=te)
    # (ROS34PW2 at rtol 1e-9 is ~1e-11 m from its own 1e-10 run over 0.5 s)
    np.testing.assert_allclose(a.y[:, :2], b.y[:, :2], rtol=0, atol=3e-11)   # m
    np.testing.assert_allclose(a.y[:, 2:], b.y[:, 2:], rtol=0, atol=1e-7)    # rad
    c = integrate(m, fields.Oscillating(0.01, 0.01, 8.0), (0.0, 0.25), y0, rtol=1e-9,
                  atol=1e-12, t_eval=te)
    assert np.abs(c.y[-1, :2] - a.y[-1, :2]).max() > 1e5 * 3e-11   # ~20 um by the gradient
    assert a.nsteps < b.nsteps / 20                          # the point of the method


def test_a_zero_gradient_on_radau_is_the_uniform_path():
    """The numpy attempt with spatial forces of a zero gradient against the
    compiled uniform-field attempt: the same steps, states to rounding."""
    m = ChainModel(table1())
    w = fields.Oscillating(0.01, 0.01, 8.0)
    a = integrate(m, w, (0.0, 0.5), rtol=1e-6)
    b = integrate(m, fields.LinearGradient(w, np.zeros((2, 2))), (0.0, 0.5), rtol=1e-6)
    assert a.nsteps == b.nsteps
    assert np.abs(m.to_internal(a.y[-1]) - m.to_internal(b.y[-1])).max() < 1e-9


@pytest.mark.parametrize("params", [table1(), table1(40)], ids=["table1", "table1_N40"])
def test_the_compiled_gradient_step_is_the_numpy_one(params):
    """A field linear in space on the compiled Radau step (the kernel's
    segment table) against the numpy attempt with ChainModel.spatial_forces:
    the same steps and Newton iterations, states to rounding, off the origin
    in a gradient that moves the swimmer."""
    m = ChainModel(params)
    f = fields.LinearGradient(fields.Oscillating(0.01, 0.01, 8.0),
                              np.array([[20.0, 5.0], [5.0, -20.0]]), origin_m=(5e-6, -8e-6))
    y0 = m.to_internal(m.straight_state(20e-6, -10e-6, 0.3))
    runs = []
    for kernel in (None, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        y, g = core.step_to(0.0, y0, 0.3, f)
        runs.append((y, g, core.nsteps, core.nnewton, core.nrejected))
    (yc, gc, *nc), (yn, gn, *nn) = runs
    assert nc == nn
    assert np.abs(yc - yn).max() < 1e-10
    assert np.abs(gc - gn).max() < 1e-8 * np.abs(gn).max()
    assert np.abs(m.to_si(yc)[:2] - m.straight_state(20e-6, -10e-6)[:2]).max() > 5e-6
