"""The time-true rig: lockstep loops are exact and do not move with CPU
load; wall mode applies each command at its own instant; safety timeouts
run on the wall clock; no parameter can block the swimmer."""

import math
import subprocess
import sys
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from conftest import RosHarness
from lockstep_helpers import (SQUARE_UM, assert_equals_offline, call, odom_arrays, params,
                              run_until, start_rig)
from mml_field_controller.coil import CoilLimits, FieldSource, SampleEmitter, SourceSettings
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.field_generator_node import FieldGeneratorNode
from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry
from mml_msgs_py.codecs import ns_to_time
from mml_sim import rig
from mml_sim.fields import SampleTrack
from mml_sim.model import ChainModel
from mml_sim.model.params import table1
from mml_sim.model.tracking import Camera
from mml_sim.swimmer_node import SwimmerNode


# ------------------------------------------------------------ the core alone
def test_sample_track_is_hermite_with_rates_and_linear_without():
    """Between samples with rates the track is the cubic through values and
    slopes (a cubic is reproduced exactly); without rates it is linear."""
    f = lambda t: np.stack([2 + t - 3 * t ** 2 + 4 * t ** 3, -t ** 3], -1)   # noqa: E731
    df = lambda t: np.stack([1 - 6 * t + 12 * t ** 2, -3 * t ** 2], -1)     # noqa: E731
    tn = np.array([0, 200_000_000, 500_000_000], dtype=np.int64)
    tr = SampleTrack()
    tr.extend(tn, f(tn * 1e-9), df(tn * 1e-9))
    q = np.linspace(0, 0.5, 41)
    assert np.allclose(tr.values(q), f(q), rtol=0, atol=1e-12)
    lin = SampleTrack()
    lin.extend(tn, f(tn * 1e-9))
    mid = 0.1
    assert np.allclose(lin.value(mid), (f(0.0) + f(0.2)) / 2, atol=1e-15)
    assert tr.horizon_ns == 500_000_000
    with pytest.raises(ValueError, match="horizon"):
        tr.extend([400_000_000], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="increasing"):
        tr.extend([600_000_000, 600_000_000], [[0.0, 0.0], [0.0, 0.0]])
    assert tr.horizon_ns == 500_000_000 and len(tr) == 3      # nothing changed


def test_sim_resumes_exactly_after_a_deadline():
    """A tick that runs out of wall time stops between two steps; resuming
    gives the same numbers, bit for bit, as one uninterrupted call."""
    m = ChainModel(table1())
    src = FieldSource(SourceSettings("oscillating", 0.01, 0.01, 8.0))
    em = SampleEmitter(src, CoilLimits(), lead_ns=500_000_000, batch_ns=100_000_000)

    def run(deadline):
        sim = rig.SwimmerSim(m, publish_period_ns=20_000_000)
        for b in SampleEmitter(FieldSource(src.s), CoilLimits(), lead_ns=em.lead,
                               batch_ns=em.batch).on_frame(0, -1):
            sim.samples(*b)
        out, calls = [], 0
        while sim.t_ns < sim.horizon_ns:
            out += sim.advance(sim.horizon_ns, deadline=deadline)
            calls += 1
        return [(o.t_ns, *o.head) for o in out if isinstance(o, rig.State)], calls

    whole, n1 = run(None)
    cut, n2 = run(0.0)                     # a deadline already passed: one step per call
    assert n1 == 1 and n2 > 20
    assert cut == whole


def test_sim_merges_only_commands_closer_than_min_hold():
    m = ChainModel(table1())
    sim = rig.SwimmerSim(m)
    assert sim.command(1_000_000, [0.01, 0.0], 250_000) == (1_000_000, False)
    assert sim.command(1_100_000, [0.02, 0.0], 250_000) == (1_000_000, True)   # merged
    assert sim.command(1_400_000, [0.03, 0.0], 250_000) == (1_400_000, False)
    # an instant before one given earlier (a clock re-anchored) acts after it
    assert sim.command(1_300_000, [0.04, 0.0], 0) == (1_400_000, False)
    sim.input_log = []
    sim.advance(2_000_000)
    assert [(t, B[0]) for t, _, B in sim.input_log] == [(1_000_000, 0.02), (1_400_000, 0.03),
                                                        (1_400_000, 0.04)]


def test_emitter_serves_a_frame_only_with_its_heading():
    """Steer mode: a frame waits for the heading answering its odometry; a
    sample gets the newest heading at or before that odometry, whatever
    arrived later."""
    em = SampleEmitter(FieldSource(SourceSettings("steer", 0.01, 0.0, 8.0)), CoilLimits(),
                       lead_ns=40_000_000, batch_ns=20_000_000)
    assert em.ready(-1)                       # no odometry yet
    assert not em.ready(0)
    em.heading(0, 0.0)
    em.heading(20_000_000, math.pi / 2)       # an answer to a later odometry, early
    assert em.ready(0)
    b = em.on_frame(0, 0)
    assert [int(t[-1]) for t, _, _ in b] == [0, 20_000_000, 40_000_000]
    assert np.allclose(np.concatenate([B for _, B, _ in b]), [[0.01, 0.0]] * 5)   # heading 0
    b = em.on_frame(20_000_000, 20_000_000)
    assert np.allclose(b[0][1], [[0.0, 0.01]] * 2, atol=1e-15)                     # then pi/2
    assert em.ready(20_000_000)     # a later frame with the same odometry (a camera's gap)
    assert not em.ready(40_000_000)
    with pytest.raises(ValueError, match="sample periods"):
        SampleEmitter(em.source, CoilLimits(), batch_ns=15_000_000)


# ------------------------------------------------------------ lockstep loops
@pytest.mark.parametrize("camera,rate_hz", [(False, 50.0), (True, 50.0), (False, 60.0)],
                         ids=["truth-50Hz", "camera", "truth-60Hz"])
def test_lockstep_ros_loop_equals_the_offline_loop(ros, camera, rate_hz):
    """Three nodes in lockstep and loop.simulate on the same scenario:
    the same head path at every odometry stamp, to 1e-9 m (it is exact:
    the same cores, the same input, the same stretches of integration) --
    also at a publish rate whose period is not a whole number of
    nanoseconds (60 Hz: node and loop round it the same way)."""
    T = 12.0
    cam = dict(camera_rate_hz=30.0, camera_latency_s=0.05, camera_noise_m=1e-6) if camera else {}
    sw, gen, ctl, odom = start_rig(ros, t_end=T, swimmer={**cam, "publish_rate_hz": rate_hz})
    run_until(ros, sw, T)
    assert_equals_offline(odom, SQUARE_UM * 1e-6, T, ros=ros,
                          camera=Camera(30.0, 0.05, 1e-6) if camera else None,
                          feedback_rate_hz=rate_hz)
    assert gen.core.late_frames == 0
    xy = odom_arrays(odom)[1]
    assert xy[-1, 0] - xy[0, 0] > 15e-6        # it swam towards the first waypoint


def _run_rig(T: float):
    h = RosHarness()
    try:
        sw, gen, ctl, odom = start_rig(h, t_end=T)
        run_until(h, sw, T)
        assert h.spin_until(lambda: odom and odom[-1].header.stamp.sec >= int(T) - 1, 10)
        t, xy = odom_arrays(odom)
        return t, xy, gen.core.late_frames
    finally:
        h.close()


def test_lockstep_is_bit_identical_with_both_cores_busy():
    """The same closed-loop scenario twice, the second time with two busy
    loops on the two cores: the head odometry is the same to the last bit."""
    T = 6.0
    a = _run_rig(T)
    burn = [subprocess.Popen([sys.executable, "-c",
                              "import time\nt=time.time()+120\nwhile time.time()<t: pass"])
            for _ in range(2)]
    try:
        b = _run_rig(T)
    finally:
        for p in burn:
            p.kill()
            p.wait()
    n = min(len(a[0]), len(b[0]))
    assert n >= 280 and a[2] == 0 and b[2] == 0
    assert np.array_equal(a[0][:n], b[0][:n]) and np.array_equal(a[1][:n], b[1][:n])


# ------------------------------------------------------------ wall mode
def test_wall_mode_commands_act_at_their_receive_instants(ros):
    """Free running at real-time factor 1: 120 alternating commands ~4 ms
    apart each act from their own instant -- the middleware's receive
    timestamp mapped onto simulated time, to the nanosecond -- unless that
    instant was already integrated when the command was taken (then at
    once, counted as late); none is lost.  (Merging is off here, so that
    commands bunched by delivery under load still each act; the merge rule
    has its own test.  Acting at tick boundaries instead would put every
    command on a tick's instant.)"""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"real_time_factor": 1.0, "marker_rate_hz": 0.0, "min_hold_s": 0.0,
         "field_timeout_s": 600.0})))
    sw.rig.sim.input_log = []
    seen = []                                  # (expected instant, B) as the node took them
    orig = sw._on_field

    def spy(msg, info=None):
        if info is not None:
            seen.append((sw.rig.sim_at(int(info["received_timestamp"])), sw.rig.sim.now_ns, msg.y))
        orig(msg, info)

    sw._on_field = spy
    pub = ros.node("cmd").create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    for k in range(120):
        pub.publish(Vector3(x=0.01, y=0.01 if k % 2 else -0.01, z=0.0))
        ros.spin_for(0.004)
    assert ros.spin_until(lambda: len([e for e in sw.rig.sim.input_log if e[1] == "hold"]) >= 120, 60)
    holds = [(t, B[1]) for t, kind, B in sw.rig.sim.input_log if kind == "hold"][:120]
    assert len(seen) == 120 and sw.rig.stats["merged"] == 0
    assert [b for _, b in holds] == [y for _, _, y in seen]      # each one acted, in order
    late, prev = 0, 0
    for (t_acted, _), (t_recv, now, _) in zip(holds, seen):
        if t_recv >= max(now, prev):
            assert t_acted == t_recv                # at its receive instant, exactly
        else:
            late += 1                               # integrated already (or an earlier one
            assert t_acted == max(now, prev)        # is later): as soon as it can
        prev = t_acted
    assert late == sw.rig.stats["late"] and late < 120


def test_step_and_run_until_are_exact(ros):
    """Paused, a command and two /mml/step calls advance exactly 2 x step_s
    and give the core's numbers bit for bit; run_until_s pauses exactly."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"start_paused": True, "step_s": 0.05, "marker_rate_hz": 0.0})))
    n = ros.node("harness")
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(Vector3(x=0.01, y=0.005, z=0.0))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    step = n.create_client(Trigger, names.STEP)
    for k in (1, 2):
        assert call(ros, step, Trigger.Request()).success
        assert ros.spin_until(lambda: sw.sim_ns == k * 50_000_000, 10)
    ros.spin_for(0.1)
    assert sw.sim_ns == 100_000_000 and sw.rig.paused
    ref = rig.SwimmerSim(ChainModel(table1()), publish_period_ns=10_000_000)
    ref.command(0, [0.01, 0.005])
    ref.advance(50_000_000)
    ref.advance(100_000_000)
    assert np.array_equal(ref.stepper.y, sw.rig.sim.stepper.y)
    assert sw.set_parameters([Parameter("run_until_s", value=0.3),
                              Parameter("real_time_factor", value=5.0)])[0].successful
    assert call(ros, n.create_client(SetBool, names.PAUSE), SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: sw.rig.paused, 10)
    assert sw.sim_ns == 300_000_000


# ------------------------------------------------------------ safety on wall time
def test_swimmer_refuses_use_sim_time(ros):
    """The swimmer is the clock: use_sim_time:=true is ignored (one error
    line), later sets are refused, and simulated time runs."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"use_sim_time": True, "real_time_factor": 2.0})))
    assert sw.get_parameter("use_sim_time").value is False
    assert not sw.set_parameters([Parameter("use_sim_time", value=True)])[0].successful
    assert ros.spin_until(lambda: sw.sim_ns > 0.1e9, 5)


def test_generator_turns_the_field_off_when_ros_time_stops(ros):
    """use_sim_time generator: when /clock stops (its owner died), the coils
    go to zero within clock_timeout_s of wall time, and back when it moves."""
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=params(
        {"mode": "constant", "use_sim_time": True, "clock_timeout_s": 0.3,
         "output_rate_hz": 100.0})))
    got = []
    n = ros.node("probe")
    n.create_subscription(Vector3, names.FIELD, got.append, qos.COMMAND)
    cp = n.create_publisher(Clock, names.CLOCK, qos.CLOCK)
    assert ros.spin_until(lambda: cp.get_subscription_count() > 0)
    for k in range(1, 60):
        cp.publish(Clock(clock=ns_to_time(k * 10_000_000)))
        ros.spin_for(0.005)
    assert got and got[-1].x == pytest.approx(0.01)
    assert ros.spin_until(lambda: "clock" in gen.core.faults, 3)    # the clock stopped
    got.clear()
    # (a sample sent just before may still be on its way)
    assert ros.spin_until(lambda: len(got) > 10 and
                          all(m.x == 0.0 and m.y == 0.0 for m in got[-10:]), 3)
    for k in range(60, 80):
        cp.publish(Clock(clock=ns_to_time(k * 10_000_000)))
        ros.spin_for(0.005)
    assert ros.spin_until(lambda: not gen.core.faults, 3)


def test_controller_goes_off_on_wall_time_when_the_clock_freezes(ros):
    """use_sim_time controller: odometry and /clock both stop; the heading
    goes to NaN within feedback_timeout_s of wall time."""
    ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=params(
        {"waypoints": [100e-6, 0.0], "feedback_timeout_s": 0.3, "use_sim_time": True})))
    n = ros.node("probe")
    headings = []
    n.create_subscription(Float64, names.HEADING, lambda m: headings.append(m.data), qos.COMMAND)
    op = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    cp = n.create_publisher(Clock, names.CLOCK, qos.CLOCK)
    assert ros.spin_until(lambda: op.get_subscription_count() > 0 and cp.get_subscription_count() > 0)
    for k in range(10):
        cp.publish(Clock(clock=ns_to_time(k * 10_000_000)))
        op.publish(make_odometry([5e-6, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(k * 10_000_000)))
        ros.spin_for(0.01)
    assert ros.spin_until(lambda: headings and math.isfinite(headings[-1]))
    assert ros.spin_until(lambda: ctl.core.stale, 3)                 # frozen clock, wall timeout
    headings.clear()
    ros.spin_for(0.2)
    assert headings and all(math.isnan(h) for h in headings)


# ------------------------------------------------------------ bounded work
def test_no_parameter_blocks_the_swimmer(ros):
    """Values the node cannot serve are refused; at the most demanding
    allowed ones (rtf 1000, max_advance_s 10, rtol 1e-7) the parameter
    service still answers each call within 0.5 s (measured: <= 0.07 s with
    both cores loaded by two busy loops; a tick works at most 0.02 s)."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"real_time_factor": 1000.0, "max_advance_s": 10.0, "rtol": 1e-7})))
    assert not sw.set_parameters([Parameter("rtol", value=1e-12)])[0].successful
    n = ros.node("client")
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(Vector3(x=0.01, y=0.01, z=0.0))
    cli = n.create_client(GetParameters, "/swimmer/get_parameters")
    worst = 0.0
    for _ in range(5):
        t0 = time.monotonic()
        r = call(ros, cli, GetParameters.Request(names=["rtol"]))
        worst = max(worst, time.monotonic() - t0)
        assert r.values[0].double_value == 1e-7
    assert worst < 0.5 and sw.sim_ns > 0


def test_a_solver_that_cannot_advance_fails_cleanly(ros, tmp_path):
    """A stretch the solver cannot finish (here: its step-size control made
    to give up at once): ERROR diagnostic, reset, pause, and the node keeps
    answering.  (A head drag of 1e300, which once stalled it, is refused
    when the file is read: tests/test_bad_input.py.)"""
    sw = ros.add(SwimmerNode(context=ros.context))
    from mml_sim import rig
    real = rig.SwimmerSim.advance

    def failing(self, *a, **kw):
        kw["max_steps"] = 0
        return real(self, *a, **kw)
    sw.rig.sim.advance = failing.__get__(sw.rig.sim)
    diags = []
    n = ros.node("probe")
    n.create_subscription(DiagnosticArray, names.DIAGNOSTICS, diags.append, qos.DIAGNOSTICS)
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(Vector3(x=0.01, y=0.01, z=0.0))
    assert ros.spin_until(lambda: sw.rig.paused and sw.rig.stats["solver_failures"] >= 1, 10)
    assert ros.spin_until(lambda: any(d.status[0].level == b"\x02" for d in diags), 3)
    assert sw.set_parameters([Parameter("real_time_factor", value=2.0)])[0].successful


def test_bad_sample_batches_are_refused_whole(ros):
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"clock_mode": "lockstep", "b_max_t": 0.02})))
    pub = ros.node("gen").create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.LOCKSTEP)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)

    def batch(times_ms, values, joints=("bx", "by", "bz")):
        m = JointTrajectory(joint_names=list(joints))
        for t, v in zip(times_ms, values):
            m.points.append(JointTrajectoryPoint(
                positions=[*v, 0.0], time_from_start=Duration(nanosec=int(t * 1e6))))
        return m

    pub.publish(batch([0, 10], [(0.01, 0.0), (0.03, 0.04)]))     # good (second one clamped)
    assert ros.spin_until(lambda: sw.rig.stats["sample_batches"] == 1)
    assert sw.rig.sim.horizon_ns == 10_000_000 and sw.rig.stats["clamped"] == 1
    for bad in (batch([20, 15], [(0.0, 0.0), (0.0, 0.0)]),           # not increasing
                batch([5], [(0.0, 0.0)]),                              # before the horizon
                batch([30], [(math.nan, 0.0)]),                        # not finite
                batch([30], [(0.0, 0.0)], joints=("x", "y"))):         # not a field
        pub.publish(bad)
    assert ros.spin_until(lambda: sw.rig.stats["rejected_batches"] == 4)
    assert sw.rig.sim.horizon_ns == 10_000_000
    assert np.allclose(sw.rig.sim.track.B[-1], [0.012, 0.016])
    assert ros.spin_until(lambda: sw.sim_ns == 10_000_000, 5)     # lockstep: up to the horizon
    ros.spin_for(0.1)
    assert sw.sim_ns == 10_000_000 and sw.rig.waiting
