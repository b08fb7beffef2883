"""The paper's qualitative results (Figs. 2-8, eq. 16), with stated tolerances."""

import math

import numpy as np
import pytest

from mml_sim.fields import AbruptTurn, Oscillating, RotatingAxis
from mml_sim.model import ChainModel, integrate
from mml_sim.model.averages import block_means
from mml_sim.model.analysis import (curl_closed_form, curl_numerical, cycle_stats,
                                    fit_circle, fit_linear_mode, fourier_mode, loop_area,
                                    run_periods, theta_loop)
from mml_sim.model.params import table1, two_link
from mml_sim.model.rigid import rigid_resistance

M = None


def model():
    global M
    if M is None:
        M = ChainModel(table1())
    return M


def test_fig2_peaks():
    """Displacement per cycle peaks between 5 and 12 Hz; speed between 30 and 70 Hz."""
    fd = [3, 5, 8, 12, 16]
    disp = [cycle_stats(model(), Oscillating(0.01, 0.01, f), rtol=1e-7).steady for f in fd]
    assert 5 <= fd[int(np.argmax(disp))] <= 12
    assert disp[0] < max(disp) and disp[-1] < max(disp)
    fs = [20, 30, 50, 70, 100]
    speed = [cycle_stats(model(), Oscillating(0.01, 0.01, f), rtol=1e-7).speed for f in fs]
    assert 30 <= fs[int(np.argmax(speed))] <= 70
    assert speed[0] < max(speed) and speed[-1] < max(speed)


@pytest.mark.parametrize("f", [3.0, 8.0, 50.0])
def test_fig3_fourier_mode_is_nearly_linear(f):
    """Psi_1(s) ~ lambda + mu s e^{i phi}: the tail's mode lies on a straight
    line in C within 5% (relative residual), and the other harmonics are
    small (< 5% of the first; the third is 3.6% at 3 Hz, the even ones vanish
    by the symmetry of eq. 11)."""
    w = Oscillating(0.01, 0.01, f)
    n = 30 if f > 12 else 10
    sol = run_periods(model(), w, n, 128, rtol=1e-8)
    s, psi1 = fourier_mode(model(), sol, w.period, 1)
    fit = fit_linear_mode(s, psi1)
    assert fit.rel_residual < 0.05
    assert fit.mu > 0
    for k in (2, 3):
        _, psik = fourier_mode(model(), sol, w.period, k)
        assert np.abs(psik).max() < 0.05 * np.abs(psi1).max()


def test_fig4_straight_swimming_with_oscillating_head():
    w = Oscillating(0.01, 0.01, 8.0)
    sol = run_periods(model(), w, 10, 64, rtol=1e-8)
    head = model().head_center(sol.y)
    tc, avg = block_means(sol.t, head, w.period)
    assert np.all(np.diff(avg[:, 0]) > 0)               # steady progress along +x
    assert np.ptp(avg[2:, 1]) < 0.05 * np.ptp(avg[2:, 0])  # and straight
    assert np.ptp(head[-64:, 1]) > 1e-6                 # while the head wiggles (Fig. 4 right)


def test_fig5_circle():
    """Eqs. 13-14: the cycle-averaged path of x_1 is a circle (rms residual < 5%
    of the radius).  The swimmer turns at Omega = 2 pi / T_max while swimming
    at v, so it circles a centre v / Omega off its axis; x_1 sits a distance
    d ~ m1/m0 (the rigid swimmer's centre of rotation) along the axis from the
    point that only translates, hence r^2 = (v / Omega)^2 + d^2 (within 10%)."""
    T_max = 10.0
    w = RotatingAxis(0.01, 0.01, 8.0, T_max=T_max)
    t = np.arange(0, int(T_max * 8) * 32 + 1) / (8 * 32)
    sol = integrate(model(), w, (0, t[-1]), t_eval=t, rtol=1e-6)
    tc, avg = block_means(sol.t, sol.y[:, :2], 1 / 8)
    c, r, resid = fit_circle(avg[8:])
    speed = cycle_stats(model(), Oscillating(0.01, 0.01, 8.0)).speed
    D = rigid_resistance(model().params)       # the straight body about x_1
    assert resid < 0.05 * r
    assert r == pytest.approx(math.hypot(speed * T_max / (2 * math.pi), D[1, 2] / D[1, 1]),
                              rel=0.10)
    # and the swimmer's heading follows the field axis (within 5 degrees)
    axis = 2 * math.pi * sol.t[-1] / T_max
    assert abs(math.remainder(sol.y[-32:, 2].mean() - axis, 2 * math.pi)) < math.radians(5)


def test_fig6_abrupt_turn():
    """Eq. 15: the swimmer heads along +x before the turn and along +y after."""
    T_max = 10.0
    w = AbruptTurn(0.01, 0.01, 8.0, T_max=T_max)
    t = np.arange(0, int(T_max * 8) * 16 + 1) / (8 * 16)
    sol = integrate(model(), w, (0, t[-1]), t_eval=t, rtol=1e-6)
    tc, avg = block_means(sol.t, sol.y[:, :2], 1 / 8)
    before = avg[(tc > 1) & (tc < 4)]
    after = avg[tc > 7]
    hb = math.atan2(*(before[-1] - before[0])[::-1])
    ha = math.atan2(*(after[-1] - after[0])[::-1])
    assert abs(hb) < 0.1
    assert abs(ha - math.pi / 2) < 0.1


def test_fig7_loop_head_tail_versus_second_link():
    """(theta_L, theta_R) encloses a loop; (theta_L, theta_2) is nearly a line."""
    w = Oscillating(0.01, 0.01, 8.0)
    sol = run_periods(model(), w, 10, 256, rtol=1e-8)
    L, R, second = theta_loop(model(), sol, w.period)
    a_LR = loop_area(L, R)
    a_L2 = loop_area(L, second)
    assert abs(a_LR) > 1e-3
    assert abs(a_L2) < 0.10 * abs(a_LR)    # "close to a single line": 5% here
    assert a_LR < 0   # traced clockwise (A-B-C-D in the paper)


def test_fig8_two_link_loop_and_headless_pair():
    w = Oscillating(0.01, 0.01, 8.0)
    m = ChainModel(two_link())
    sol = run_periods(m, w, 10, 256, rtol=1e-8)
    L, R, _ = theta_loop(m, sol, w.period)
    assert abs(loop_area(L, R)) > 1e-3
    assert (sol.y[-1, 0] - sol.y[-257, 0]) > 0         # it swims, tail first
    mh = ChainModel(two_link(with_head=False))
    solh = run_periods(mh, w, 10, 256, rtol=1e-8)
    Lh, Rh, _ = theta_loop(mh, solh, w.period)
    assert abs(loop_area(Lh, Rh)) < 1e-6 * abs(loop_area(L, R)) + 1e-12
    assert abs(solh.y[-1, 0] - solh.y[-257, 0]) < 1e-4 * (sol.y[-1, 0] - sol.y[-257, 0])


def test_eq16_curl_closed_form_equals_the_model():
    """App. B's closed form of curl(g_L, g_R)(0,0) equals the model's own,
    differentiated numerically (1e-6 relative)."""
    m = ChainModel(two_link())
    assert curl_numerical(m) == pytest.approx(curl_closed_form(), rel=1e-6)


def test_eq16_ratio_tends_to_one():
    """Delta x / (area x curl(0,0)) -> 1 as the transverse amplitude shrinks."""
    m = ChainModel(two_link())
    curl = curl_closed_form()
    errs = []
    for By in (4e-3, 2e-3, 1e-3):
        w = Oscillating(0.01, By, 8.0)
        sol = run_periods(m, w, 10, 256, rtol=1e-10, atol=1e-12)
        L, R, _ = theta_loop(m, sol, w.period)
        dx = sol.y[-1, 0] - sol.y[-257, 0]
        errs.append(abs(dx / (loop_area(L, R) * curl) - 1))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-3
    # with the exact (spectral) loop area the approach is cleanly second
    # order in By: halving By quarters the error (the shoelace's 1e-4 bias
    # on the area used to blur this)
    for a, b in zip(errs, errs[1:]):
        assert 3.6 < a / b < 4.4


def test_loop_area_is_exact_for_a_smooth_loop():
    """A band-limited loop sampled 16 times: the spectral area is exact to
    rounding; the inscribed polygon (shoelace) falls short by O(1/n^2)."""
    t = np.linspace(0, 2 * np.pi, 17)
    a, b = 2 * np.cos(t), np.sin(t) + 0.3 * np.sin(2 * t)
    assert loop_area(a, b) == pytest.approx(2 * np.pi, rel=1e-13)
    assert loop_area(a[:-1], b[:-1]) == pytest.approx(2 * np.pi, rel=1e-13)
    assert loop_area(a, -b) == pytest.approx(-2 * np.pi, rel=1e-13)
    short = 1 - loop_area(a, b, "shoelace") / (2 * np.pi)
    assert 0.02 < short < 0.03          # sin(2 pi/16)/(2 pi/16) - 1 = -2.6 %
