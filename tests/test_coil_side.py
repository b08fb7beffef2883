"""Field generator and controller: waveforms, limits, phase, timeouts, bad
waypoints, and the closed loop end to end (in-process, simulated time)."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Vector3
from nav_msgs.msg import Odometry, Path
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from mml_field_controller.coil import CoilLimits, FieldSource, SourceSettings
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.field_generator_node import FieldGeneratorNode
from mml_field_controller.guidance import Guidance, check_waypoints
from mml_sim.model.rigid import pivot_offset
from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry, odometry_to_np
from mml_msgs_py.codecs import ns_to_time, time_to_ns
from mml_sim import fields
from mml_sim.model import ChainModel
from mml_sim.model.analysis import cycle_stats
from mml_sim.model.params import table1
from lockstep_helpers import SQUARE_UM


@pytest.mark.parametrize("mode,ref", [
    ("oscillating", fields.Oscillating(0.01, 0.02, 8.0)),
    ("rotating", fields.RotatingAxis(0.01, 0.02, 8.0, T_max=4.0)),
    ("turn", fields.AbruptTurn(0.01, 0.02, 8.0, T_max=4.0)),
    ("constant", fields.Constant(0.01, 0.02)),
])
def test_source_modes_are_the_core_waveforms(mode, ref):
    src = FieldSource(SourceSettings(mode, 0.01, 0.02, 8.0, 4.0))
    for t in np.linspace(0, 5, 37):
        assert np.allclose(src(t), ref(t), rtol=0, atol=1e-15)


def test_phase_continuous_on_frequency_change():
    src = FieldSource(SourceSettings("oscillating", 0.01, 0.01, 8.0))
    t = 0.3
    before = src(t)
    src.update(SourceSettings("oscillating", 0.01, 0.01, 20.0), t)
    assert np.allclose(src(t), before, atol=1e-15)
    # and runs at the new frequency afterwards
    assert np.allclose(src(t + 1 / 20.0), before, atol=1e-12)


def test_coil_limits():
    c = CoilLimits(b_max_t=0.01, slew_t_per_s=1.0)
    B = c.apply([0.03, 0.04], 1e-3)          # clamp to 0.01, then slew 1 mT per ms
    assert np.hypot(*B) == pytest.approx(1e-3)
    for _ in range(20):
        B = c.apply([0.03, 0.04], 1e-3)
    assert np.allclose(B, [0.006, 0.008])
    assert c.clamped == 21 and c.slew_limited == 9   # the 10th step is exactly the limit


def test_bad_waypoints_refused():
    for bad, why in [([], "empty"), ([[0, math.nan]], "NaN"), ([[1, 2, 3]], "pairs")]:
        with pytest.raises(ValueError, match=why):
            check_waypoints(bad)


@pytest.mark.parametrize("rate_hz", [30.0, 50.0])
def test_cycle_average_of_a_sparsely_sampled_stroke(rate_hz):
    """A head oscillating +-15 um at 8 Hz about a point, sampled like a 30 Hz
    camera or the 50 Hz odometry: the guidance's one-period average stays
    within 0.3 um of the point at every sample (a plain mean of the 3-6
    samples in the window is off by up to ~1.6 um)."""
    g = Guidance()
    c = np.array([40e-6, -7e-6])
    worst = 0.0
    for k, t in enumerate(np.arange(0.0, 3.0, 1.0 / rate_hz)):
        xy = c + 15e-6 * np.array([0.3, 1.0]) * math.sin(2 * math.pi * 8.0 * t + 0.3)
        g.update(t, xy)
        if t > 0.2:
            worst = max(worst, float(np.hypot(*(g.averaged() - c))))
    assert worst < 0.3e-6


def test_pivot_offset_of_table1():
    assert pivot_offset(table1()) == pytest.approx(39.2e-6, rel=0.01)


@pytest.mark.parametrize("mode,ref", [
    ("oscillating", fields.Oscillating(0.01, 0.01, 8.0)),
    ("rotating", fields.RotatingAxis(0.01, 0.01, 8.0, T_max=0.5)),
    ("turn", fields.AbruptTurn(0.01, 0.01, 8.0, T_max=0.5)),
])
def test_generator_publishes_the_waveform_samples(ros, mode, ref):
    """In simulated time driven by the test's /clock: every published sample
    equals the core's formula at one of the published clock times."""
    from rosgraph_msgs.msg import Clock
    ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=[
        Parameter("mode", value=mode), Parameter("t_max_s", value=0.5),
        Parameter("output_rate_hz", value=500.0), Parameter("use_sim_time", value=True)]))
    got = []
    n = ros.node("probe")
    n.create_subscription(Vector3, names.FIELD, got.append, qos.COMMAND)
    cp = n.create_publisher(Clock, names.CLOCK, qos.CLOCK)
    assert ros.spin_until(lambda: cp.get_subscription_count() > 0)
    times = []
    for k in range(1, 200):
        t_ns = k * 3_000_000
        times.append(t_ns * 1e-9)
        cp.publish(Clock(clock=ns_to_time(t_ns)))
        ros.spin_for(0.002)
    assert len(got) > 50
    refs = np.array([ref(t) for t in times])
    for m in got:
        d = np.min(np.hypot(refs[:, 0] - m.x, refs[:, 1] - m.y))
        assert d < 1e-12
    assert np.ptp([m.y for m in got]) > 0.005


def test_generator_steer_mode_and_heading_timeout(ros):
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=[
        Parameter("mode", value="steer"), Parameter("heading_timeout_s", value=0.3)]))
    got = []
    n = ros.node("probe")
    n.create_subscription(Vector3, names.FIELD, got.append, qos.COMMAND)
    hp = n.create_publisher(Float64, names.HEADING, qos.COMMAND)
    assert ros.spin_until(lambda: len(got) > 5)
    assert all(m.x == 0.0 and m.y == 0.0 for m in got)      # no heading yet: off
    assert ros.spin_until(lambda: hp.get_subscription_count() > 0)
    hp.publish(Float64(data=math.pi / 2))
    assert ros.spin_until(lambda: gen.core.source.heading == math.pi / 2)
    got.clear()
    # mean axis now +y: Bx = -B_perp sin(wt), By = B_par = 0.01 (samples in
    # flight when the list was cleared may still be the old ones)
    assert ros.spin_until(lambda: len(got) > 10 and np.allclose([m.y for m in got[-10:]], 0.01))
    assert np.ptp([m.x for m in got[-10:]]) > 0
    assert ros.spin_until(lambda: "controller" in gen.core.faults, 3)   # controller went quiet
    got.clear()
    assert ros.spin_until(lambda: len(got) > 10 and
                          all(m.x == 0.0 and m.y == 0.0 for m in got[-10:]))
    hp.publish(Float64(data=math.inf))                      # invalid: refused
    assert ros.spin_until(lambda: gen.core.rejected_headings == 1)


def test_controller_feedback_timeout_and_bad_paths(ros):
    ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter("waypoints", value=[100e-6, 0.0]), Parameter("feedback_timeout_s", value=0.2)]))
    n = ros.node("probe")
    headings = []
    n.create_subscription(Float64, names.HEADING, lambda m: headings.append(m.data), qos.COMMAND)
    op = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    pp = n.create_publisher(Path, names.WAYPOINTS, 10)      # rclpy's default profile
    assert ros.spin_until(lambda: op.get_subscription_count() > 0)
    for k in range(5):
        op.publish(make_odometry([5e-6, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(k * 10_000_000)))
    assert ros.spin_until(lambda: len(headings) >= 5)
    assert headings[-1] == pytest.approx(0.0, abs=1e-9)      # towards +x
    assert ros.spin_until(lambda: ctl.core.stale, 3)              # feedback stopped
    headings.clear()
    ros.spin_for(0.2)
    assert headings and all(math.isnan(h) for h in headings)  # field off
    op.publish(make_odometry([5e-6, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(60_000_000)))
    assert ros.spin_until(lambda: not ctl.core.stale)
    # bad paths are refused and change nothing
    before = ctl.core.guidance.waypoints.copy()
    assert ros.spin_until(lambda: pp.get_subscription_count() > 0)
    in_map = Path()
    in_map.header.frame_id = "map"
    in_map.poses = [PoseStamped()]
    pp.publish(in_map)
    assert ros.spin_until(lambda: ctl.core.rejected_paths == 1)
    assert "frame 'map'" in ctl.core.last_rejection and "TF" in ctl.core.last_rejection
    bad = Path()
    ps = PoseStamped()
    ps.pose.position.x = math.nan
    bad.poses = [ps]
    pp.publish(bad)
    assert ros.spin_until(lambda: ctl.core.rejected_paths == 2)
    assert np.array_equal(ctl.core.guidance.waypoints, before)
    r = ctl.set_parameters([Parameter("waypoints", value=[1.0, math.nan])])[0]
    assert not r.successful and "NaN" in r.reason


def run_square(ros, **swimmer_params):
    """Swimmer + generator (steer) + controller on one executor, in lockstep:
    the numbers do not depend on the machine's speed."""
    from lockstep_helpers import start_rig
    sw, gen, ctl, odom = start_rig(ros, t_end=200.0, swimmer=swimmer_params)
    assert ros.spin_until(lambda: ctl.core.state == "done", 300), \
        f"stopped at waypoint {ctl.core.guidance.index}, sim t={sw.sim_ns * 1e-9:.1f}s"
    assert gen.core.late_frames == 0            # every frame waited for its heading
    return sw, ctl, odom


def check_square(ctl, odom):
    g = ctl.core.guidance
    assert not g.skipped and [i for i, _, _ in g.reached] == [0, 1, 2, 3]
    speed = cycle_stats(ChainModel(table1()), fields.Oscillating(0.01, 0.01, 8.0)).speed
    t = np.array([time_to_ns(m.header.stamp) * 1e-9 for m in odom])
    xy = np.array([odometry_to_np(m)["xy"] for m in odom])
    prev_t = 0.0
    for (i, t_reach, miss), w in zip(g.reached, SQUARE_UM * 1e-6):
        # the averaged head position came within 10 um of the waypoint
        assert miss <= 10e-6
        # and so did the true head position averaged over the last period
        # (time average on a fine grid of the interpolated odometry)
        grid = np.linspace(t_reach - 0.125, t_reach, 200)
        truth = np.array([np.interp(grid, t, xy[:, 0]).mean(), np.interp(grid, t, xy[:, 1]).mean()])
        assert np.hypot(*(truth - w)) <= 10e-6
        # each leg within twice its straight-line distance / steady speed
        assert t_reach - prev_t <= 2 * 100e-6 / speed
        prev_t = t_reach


def test_closed_loop_square_ground_truth(ros):
    sw, ctl, odom = run_square(ros)
    check_square(ctl, odom)


def test_closed_loop_square_camera_feedback(ros):
    sw, ctl, odom = run_square(ros, camera_rate_hz=30.0, camera_latency_s=0.05,
                               camera_noise_m=1e-6)
    check_square(ctl, odom)


def test_offline_guidance_study_without_ros(tmp_path):
    """The pure guidance law with the core: two legs reached within tolerance,
    each within twice distance / steady speed, and the plot is written."""
    from mml_field_controller.guidance import GuidanceSettings
    from mml_field_controller.loop import plot, simulate
    wp = SQUARE_UM[:2] * 1e-6                      # two 100 um legs with a 90 degree turn
    r = simulate(ChainModel(table1()), wp, GuidanceSettings(), t_end=45.0)
    assert [i for i, _, _ in r["reached"]] == [0, 1] and not r["skipped"]
    speed = cycle_stats(ChainModel(table1()), fields.Oscillating(0.01, 0.01, 8.0)).speed
    t1, t2 = r["reached"][0][1], r["reached"][1][1]
    assert t1 <= 2 * 100e-6 / speed and t2 - t1 <= 2 * 100e-6 / speed
    assert all(miss <= 5e-6 for _, _, miss in r["reached"])
    png = plot(r, wp, tmp_path / "g.png")
    assert png.stat().st_size > 10_000


def test_generator_parameters_change_at_run_time_with_continuous_phase(ros):
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=[
        Parameter("mode", value="oscillating")]))
    import copy
    old = copy.deepcopy(gen.core.source)
    r = gen.set_parameters([Parameter("frequency_hz", value=20.0)])[0]
    assert r.successful and gen.core.source.s.frequency_hz == 20.0
    tc = gen.core.source._t_phase                  # the instant the change took effect
    assert tc >= old._t_phase
    assert np.allclose(gen.core.source(tc), old(tc), rtol=0, atol=1e-12)     # continuous there
    # one 20 Hz period later, the same value (tc + 0.05 is off by up to one
    # ulp of the system clock, 2.4e-7 s: 3e-7 T of a 0.01 T, 20 Hz wave)
    assert np.allclose(gen.core.source(tc + 1 / 20.0), old(tc), rtol=0, atol=1e-6)
    assert not gen.set_parameters([Parameter("mode", value="spin")])[0].successful
    assert not gen.set_parameters([Parameter("frequency_hz", value=-1.0)])[0].successful
    assert gen.set_parameters([Parameter("mode", value="constant"),
                               Parameter("b_perp_t", value=0.0)])[0].successful
    assert np.allclose(gen.core.source(gen.core.ros_now()), [0.01, 0.0])
    assert gen.set_parameters([Parameter("b_max_t", value=0.005)])[0].successful
    assert np.allclose(gen.core.coils.apply([0.01, 0.0], 1.0), [0.005, 0.0])
