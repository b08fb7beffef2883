"""The model-predictive law (law:=mpc, mml_field_controller.mpc): its
pieces against known answers, its prediction against the core, the closed
loop against issue 17's targets, and the node in lockstep against the
offline loop."""

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from mml_field_controller.mpc import MPCSettings, Shadow, gauss_newton, rotated, straight_speed
from mml_field_controller.paths import Polyline
from mml_sim import fields
from mml_sim.model import ChainModel
from mml_sim.model.integrate import integrate
from mml_sim.model.params import table1
from mml_sim.model.rigid import pivot_offset

from lockstep_helpers import assert_equals_offline, run_until, start_rig
from test_tracking import _square, check_targets

MODEL = ChainModel(table1())


def test_polyline_distance_and_arc_length():
    pl = Polyline([[0, 0], [10, 0], [10, 10]])
    d, s = pl.project(np.array([[5.0, 2.0], [12.0, 4.0], [13.0, -1.0], [-3.0, 0.0]]))
    assert np.allclose(d, [2.0, 2.0, math.hypot(3, 1), 3.0])
    assert np.allclose(s, [5.0, 14.0, 10.0, 0.0])
    # only the segments asked for: the second alone
    d, s = pl.project(np.array([[5.0, 2.0]]), 1)
    assert np.allclose(d, [5.0]) and np.allclose(s, [12.0])
    assert pl.window(9.0, 11.0) == (0, 2) and pl.window(11.0, 12.0) == (1, 2)


def test_gauss_newton_solves_a_bounded_linear_least_squares():
    """A linear residual: one step is exact when the box does not bind,
    and the clipped answer is the box-constrained optimum when the
    unconstrained one lies outside on one side (lsq_linear's answer)."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(12, 3))
    b = A @ np.array([0.1, -0.05, 0.02]) + 0.01 * rng.normal(size=12)
    x, cost = gauss_newton(lambda x: A @ x - b, np.zeros(3), 1.0, 2)
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    assert np.allclose(x, ref, atol=1e-6) and cost == pytest.approx(np.sum((A @ ref - b) ** 2))
    b2 = A @ np.array([3.0, 0.0, 0.0])
    x, _ = gauss_newton(lambda x: A @ x - b2, np.zeros(3), 0.5, 8)
    want = lsq_linear(A, b2, bounds=(-0.5, 0.5)).x
    assert np.all(np.abs(x) <= 0.5) and x[0] == pytest.approx(0.5)
    assert np.sum((A @ x - b2) ** 2) <= np.sum((A @ want - b2) ** 2) * 1.05


def test_settings_are_checked():
    for bad in (dict(horizon_s=0.0), dict(step_s=-1.0), dict(latency_s=math.nan),
                dict(intervals=0), dict(iterations=1.5)):
        with pytest.raises(ValueError):
            MPCSettings(**bad)


def test_straight_speed_is_the_swimmers_drift():
    """The reference speed of the plan: Table 1 at 8 Hz drifts ~6.5 um/s
    (the demo's legs: 100 um in ~13-15 s with the turns)."""
    v = straight_speed(MODEL, 0.01, 0.01, 8.0)
    assert 6.0e-6 < v < 7.0e-6


def _truth(heading_knots, t_end, y0):
    tk, hk = heading_knots
    f = fields.Steered(lambda t: float(np.interp(t, tk, hk)), 0.01, 0.01, 8.0)
    te = np.linspace(0.0, t_end, int(round(t_end * 8 * 16)) + 1)
    sol = integrate(MODEL, f, (0.0, t_end), y0, t_eval=te, rtol=1e-6, breakpoints=tk[1:-1])
    return te, sol.y


def test_the_shadow_anchored_to_measurements_predicts_the_core():
    """A shadow started 8 um and 0.15 rad off the true swimmer, fed the
    same headings, is re-anchored on the period averages after 1 s; its
    rollout then predicts the true averaged head over the next 2.5 s (a turn
    of 0.8 rad) within 0.5 um -- the plan sees what the core will do."""
    lat = 0.16
    # the commands, and the heading the coils apply (lat later)
    ct = np.array([0.0, 1.0, 2.0, 3.5, 6.0])
    ch = np.array([0.3, 0.3, 0.6, 1.1, 1.1])
    y0 = MODEL.straight_state(0.0, 0.0, 0.3)
    te, ys = _truth((np.r_[0.0, ct[1:] + lat], ch), 4.0, y0)
    head = MODEL.head_center(ys)
    piv = head + pivot_offset(MODEL.params) * np.stack([np.cos(ys[:, 2]), np.sin(ys[:, 2])], 1)
    sh = Shadow(MODEL, 0.01, 0.01, 8.0, lat)
    sh.start(0.0, head[0] + [8e-6, -3e-6], 0.3 + 0.15)
    for t in np.arange(0.0, 1.0, 0.04):
        sh.command(t, float(np.interp(t, ct, ch)))
    avg = sh.advance(1.0)
    win = (te >= 1.0 - 0.125 - 1e-12) & (te <= 1.0 + 1e-12)
    measured = (head[win][1:] + head[win][:-1]).sum(0) / (2 * (win.sum() - 1)), \
        (piv[win][1:] + piv[win][:-1]).sum(0) / (2 * (win.sum() - 1))
    assert np.hypot(*(avg[0] - measured[0])) > 5e-6        # it was off
    sh.anchor(avg, measured)
    fut_t = np.array([1.0, 2.0, 3.5, 3.66])
    fut_h = np.interp(fut_t, ct, ch)
    tev = np.linspace(1.0, 4.0, 3 * 128 + 1)
    heads, _ = sh.rollout(fut_t, fut_h, 4.0, tev)
    m = 16
    cs = np.cumsum(np.vstack([[0, 0], (heads[1:] + heads[:-1]) / 2]), 0)
    pred = (cs[m::8] - cs[:-m:8][:len(cs[m::8])]) / m
    j = np.searchsorted(te, tev[m::8] - 1e-12)
    ct_ = np.cumsum(np.vstack([[0, 0], (head[1:] + head[:-1]) / 2]), 0)
    true = (ct_[j] - ct_[j - m]) / m
    err = np.hypot(*(pred - true).T)
    assert err.max() < 0.5e-6, err.max()
    # and the turn is real: the averaged head moved ~20 um, off the straight line
    assert np.hypot(*(true[-1] - true[0])) > 15e-6


def test_a_turned_plan_is_the_turned_rollout():
    """What a decision's Jacobian and trial steps use instead of rollouts:
    the base rollout with its increments turned by the change of the
    field's axis.  Against full rollouts of plans that turn 0.05 rad (a
    finite-difference step) and 0.6 rad (a whole turn-rate-limited trial)
    more over 8 s: the period-averaged heads agree within 0.05 um (0.05
    rad; measured 0.017) and 0.5 um (0.6 rad; measured 0.20) while the
    turned plans' heads are 1.4 and 16 um from the base's; the base itself
    is returned to rounding."""
    lat = 0.16
    sh = Shadow(MODEL, 0.01, 0.01, 8.0, lat)
    sh.start(0.0, np.zeros(2), 0.2)
    for t in np.arange(0.0, 1.0, 0.04):
        sh.command(t, 0.2)
    sh.advance(1.0)
    knots = 1.0 + np.array([0.0, 2.6, 5.2, 7.8])
    hk = np.array([0.2, 0.5, 0.5, 0.1])
    te = np.linspace(1.0, 1.0 + 64 * 0.125, 64 * 16 + 1)
    heads, pivots = sh.rollout(knots, hk, te[-1], te)
    base = {"hk": hk, "heads": heads, "pivots": pivots}
    h0, p0 = rotated(base, np.zeros(te.size))
    assert np.abs(h0 - heads).max() < 1e-18 and np.abs(p0 - pivots).max() < 1e-18

    def means(x):
        c = np.cumsum(np.vstack([[0, 0], (x[1:] + x[:-1]) / 2]), 0)
        return (c[16::8] - c[:-16:8][:len(c[16::8])]) / 16

    for dh, tol, moved in ((np.array([0.0, 0.0, 0.05, 0.05]), 0.05e-6, 1e-6),
                           (np.array([0.0, 0.6, 0.6, 0.6]), 0.5e-6, 10e-6)):
        full, _ = sh.rollout(knots, hk + dh, te[-1], te)
        turned, _ = rotated(base, np.interp(te, knots + lat, dh))
        err = np.hypot(*(means(turned) - means(full)).T).max()
        assert err < tol, err
        assert np.hypot(*(means(full) - means(heads)).T).max() > moved


def test_mpc_meets_the_tracking_targets_on_the_square():
    """Table 1 at 8 Hz, 25 Hz feedback, start off the waypoints: the
    issue's targets, measured from the true head path; and every decision
    in real time (solve time < the decision step) is reported, not asserted
    (load varies: see benchmarks/bench_mpc.py for the figures)."""
    tr = _square(law="mpc")
    check_targets(tr)
    # better than the corner law whose pivot path it starts from (6.8 /
    # 14.0 um): seeing the corner 8 s ahead it swings the head out a little
    # before turning and dips inside less (measured 5.9 / 11.2 um); and far
    # better than the old line of sight (30.7 / 70.3 um)
    ref = _square(law="corner")
    assert tr.cross_track_rms_m < ref.cross_track_rms_m - 0.5e-6
    assert tr.cross_track_max_m < ref.cross_track_max_m - 2e-6


def test_mpc_node_in_lockstep_is_the_offline_loop(ros):
    """law:=mpc in the controller node builds its planner from the rig's
    announcements (swimmer design, generator waveform and lead) and, in
    lockstep, steers exactly as the offline loop does (1e-9 m at every
    odometry stamp); the status reports its decisions and solve times."""
    wp = np.array([[70, 0], [70, 45]]) * 1e-6
    T = 16.0
    sw, gen, ctl, odom = start_rig(
        ros, t_end=T, waypoints=wp, controller_params={"law": "mpc"},
        wait_for=lambda sw, gen, ctl: ctl.core.guidance.planner is not None)
    run_until(ros, sw, T)
    assert_equals_offline(odom, wp, T, ros=ros, law="mpc")
    v = ctl._values()
    assert v["mpc_decisions"] >= 12 and 0 < v["mpc_solve_median_s"] <= v["mpc_solve_max_s"]
    assert ctl.core.guidance.reached and ctl.core.guidance.reached[0][0] == 0


def test_mpc_without_the_rigs_announcements_keeps_the_field_off(ros):
    """No swimmer design yet: the law cannot model the rig, so the field
    stays off with a WARN saying why (never a guess of the swimmer)."""
    from rclpy.parameter import Parameter
    from mml_field_controller.controller_node import ControllerNode
    ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter("law", value="mpc"), Parameter("waypoints", value=[1e-4, 0.0])]))
    assert ctl.core.guidance.planner is None
    assert ctl.core.guidance.update(0.0, [0.0, 0.0], 0.0) is None
    lvl, msg = ctl.core.level()
    assert lvl == 1 and "waiting for the swimmer's design" in msg


def test_mpc_horizon_is_a_distance_so_a_fast_swimmer_keeps_to_the_path():
    """The two-link swimmer swims 10.1 um/s, 1.6x Table 1: its horizon is
    the time to swim 50 um (4.9 s), not Table 1's 7.7 s, which would reach
    past the next corner and cut it (measured: waypoints missed, 85 um RMS);
    with it the issue's targets hold (measured 5.8 / 10.6 um)."""
    from mml_field_controller.loop import GENERATOR, make_planner
    from mml_field_controller.guidance import GuidanceSettings
    from mml_sim.model import preset
    m = ChainModel(preset("two_link"))
    pl = make_planner(m, GENERATOR, GuidanceSettings.for_rig(m.params, 8.0, law="mpc"))
    assert pl.horizon_s == pytest.approx(50e-6 / pl.speed) and 4.5 < pl.horizon_s < 5.5
    assert make_planner(MODEL, GENERATOR, GuidanceSettings(law="mpc")).horizon_s == \
        pytest.approx(50e-6 / straight_speed(MODEL, 0.01, 0.01, 8.0))
    check_targets(_square(law="mpc", name="two_link"))


@pytest.mark.parametrize("n_tail", [13, 14, 15])
def test_the_shadow_follows_the_core_at_any_tail_length(n_tail):
    """Regression: the shadow once transposed its states when the number of
    samples per period plus one (17) equalled the state size (n_tail 14):
    its state was then wrong by ~1.  Advanced period by period, it stays on
    a direct integration of the same field, and its period averages are the
    trapezoid means of that integration's head."""
    model = ChainModel(table1(n_tail=n_tail))
    assert (model.n_state == Shadow.SAMPLES + 1) == (n_tail == 14)
    sh = Shadow(model, 0.01, 0.01, 8.0, 0.0, rtol=1e-8)
    sh.start(0.0, (0.0, 0.0), 0.0)
    sh.command(0.0, 0.2)
    y0 = sh.y.copy()
    for k in range(1, 5):
        avg = sh.advance(k * 0.125)
    f = fields.Steered(lambda t: 0.2, 0.01, 0.01, 8.0)
    te = np.linspace(0.375, 0.5, Shadow.SAMPLES + 1)
    sol = integrate(model, f, (0.0, 0.5), y0, t_eval=np.r_[0.0, te], rtol=1e-8)
    assert np.abs(sh.y - sol.y[-1]).max() < 1e-6 * (1 + np.abs(sol.y[-1]).max())
    head = model.head_center(sol.y[1:])
    want = (head[1:] + head[:-1]).sum(0) / (2 * Shadow.SAMPLES)
    assert np.hypot(*(avg[0] - want)) < 1e-9, np.hypot(*(avg[0] - want))
