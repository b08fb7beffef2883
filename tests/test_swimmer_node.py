"""The swimmer node, in-process and launch-free (private context per test)."""

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, Vector3
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_srvs.srv import SetBool, Trigger

from mml_msgs_py import names, qos
from mml_msgs_py.convert import odometry_to_np, posearray_to_np
from mml_msgs_py.node_utils import time_to_ns
from mml_sim.fields import Oscillating, SampledHold
from mml_sim.model import ChainModel, integrate
from mml_sim.model.analysis import cycle_stats
from mml_sim.model.params import table1
from mml_sim.model.integrate import SolverError
from mml_sim.swimmer_node import SwimmerNode


def make(ros, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(SwimmerNode(context=ros.context, parameter_overrides=overrides))


class Listener:
    def __init__(self, ros, topic, mtype, q=qos.STATE):
        self.msgs = []
        self.node = ros.node(f"listen_{abs(hash(topic)) % 10**6}")
        self.sub = self.node.create_subscription(mtype, topic, self.msgs.append, q)


def field_publisher(ros, node=None):
    """A /mml/field publisher already matched with the swimmer."""
    pub = (node or ros.node("cmd")).create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    return pub


def call(ros, client, req, timeout=5.0):
    assert ros.spin_until(client.service_is_ready, timeout)
    fut = client.call_async(req)
    assert ros.spin_until(fut.done, timeout)
    return fut.result()


def test_topic_round_trip(ros):
    sw = make(ros)
    odom = Listener(ros, names.HEAD_ODOM, Odometry)
    seg = Listener(ros, names.SEGMENTS, PoseArray)
    clock = Listener(ros, names.CLOCK, Clock, qos.CLOCK)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: len(odom.msgs) > 5 and len(seg.msgs) > 5 and len(clock.msgs) > 5)
    assert np.allclose(sw.B, [0.01, 0.0])
    o = odom.msgs[-1]
    assert o.header.frame_id == "world" and o.child_frame_id == "head"
    xy, yaw = posearray_to_np(seg.msgs[-1])
    assert xy.shape == (11, 2)
    # head pose is the head segment's midpoint at theta_1
    assert odometry_to_np(o)["xy"][0] == pytest.approx(5e-6, abs=1e-7)
    assert time_to_ns(clock.msgs[-1].clock) > 0


def test_constant_field_turns_the_swimmer_into_alignment(ros):
    """Through the node: tan(a/2) decays as exp(-k t), k = m B / zeta_rot of the
    straight swimmer (the core's analytic limit), within 5%; odometry follows."""
    sw = make(ros, initial_theta_rad=0.5, real_time_factor=1.0)
    odom = Listener(ros, names.HEAD_ODOM, Odometry)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: sw.stats["commands"] == 1)
    t0, a0 = sw.sim_ns * 1e-9, float(sw.stepper.y[2:].mean())
    assert ros.spin_until(lambda: sw.sim_ns * 1e-9 > t0 + 0.06, 10)
    t1, a1 = sw.sim_ns * 1e-9, float(sw.stepper.y[2:].mean())
    p = table1()
    l, eta = p.lengths, p.eta
    a = np.r_[0, np.cumsum(l)[:-1]]
    m0, m1 = np.sum(eta * l), np.sum(eta * ((a + l) ** 2 - a ** 2) / 2)
    m2 = np.sum(eta * ((a + l) ** 3 - a ** 3) / 3)
    k = np.sum(p.magnetization * l) * 0.01 / (m2 - m1 ** 2 / m0)
    expected = 2 * math.atan(math.tan(a0 / 2) * math.exp(-k * (t1 - t0)))
    assert a1 == pytest.approx(expected, rel=0.05)
    yaws = [odometry_to_np(m)["yaw"] for m in odom.msgs[-10:]]
    assert all(np.diff(yaws) <= 1e-9)        # monotonically into the field
    assert yaws[-1] < 0.5


def test_fidelity_against_the_offline_core(ros):
    """A test publisher samples eq. 11 (8 Hz) at 500 Hz of simulated time --
    B(k * 2 ms), sent as soon as /clock passes k * 2 ms -- and the node holds
    each sample: displacement per cycle within 3% of the offline core's.
    At real-time factor 0.1 a node tick covers well under 1 ms of simulated
    time, so every sample takes effect within that of its instant.

    When the process stalls, samples arrive late or merged, and the held
    input itself departs from eq. 11 (in 10 runs it moved the drift by up to
    1.3%).  So the node is also held to the offline core fed the field the
    node actually held: the head's path agrees to 20 nm at every odometry
    stamp (observed <= 2 nm), which tells a node fault from a late input."""
    sw = make(ros, real_time_factor=0.1, tick_hz=500.0, publish_rate_hz=200.0, marker_rate_hz=0.0)
    wave = Oscillating(0.01, 0.01, 8.0)
    n = ros.node("generator_under_test")
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    odom = []
    state = {"k": 0}
    dt_ns = 2_000_000

    def on_clock(msg):
        t_ns = time_to_ns(msg.clock)
        due = None
        while state["k"] * dt_ns <= t_ns:        # the newest sample instant passed
            due = state["k"] * dt_ns * 1e-9
            state["k"] += 1
        if due is not None:
            Bx, By = wave(due)
            pub.publish(Vector3(x=float(Bx), y=float(By), z=0.0))

    n.create_subscription(Clock, names.CLOCK, on_clock, qos.CLOCK)
    n.create_subscription(Odometry, names.HEAD_ODOM, odom.append, qos.STATE)
    held = []                                     # (from time s, field T) as integrated
    advance = sw.stepper.advance_to

    def recording_advance(t_end, B):
        if not held or not np.array_equal(held[-1][1], B):
            held.append((sw.stepper.t, np.array(B, dtype=float)))
        return advance(t_end, B)

    sw.stepper.advance_to = recording_advance
    assert ros.spin_until(lambda: sw.sim_ns >= 12 * wave.period * 1e9, 90)
    t = np.array([time_to_ns(m.header.stamp) * 1e-9 for m in odom])
    x = np.array([m.pose.pose.position.x for m in odom])
    T = wave.period
    # the offline core on the node's own held input, at the odometry stamps
    m = ChainModel(table1())
    hold = SampledHold([h[0] for h in held], [h[1] for h in held])
    off = integrate(m, hold, (0.0, t[-1]), t_eval=t, rtol=1e-9, atol=1e-11)
    assert np.abs(m.head_center(off.y)[:, 0] - x).max() < 20e-9
    # time average of each period on a fine grid of the interpolated odometry:
    # a plain mean of the samples in a period is biased by every odometry
    # message lost under load (a 15 um stroke against a 0.8 um drift)
    means = [np.interp(np.linspace(k * T, (k + 1) * T, 400), t, x).mean() for k in range(4, 12)]
    d_node = (means[-1] - means[0]) / (len(means) - 1)
    d_core = cycle_stats(ChainModel(table1()), wave).steady
    assert sw.stats["commands"] > 0.5 * 12 * 62.5      # most 2 ms samples sent (not merged)
    assert d_node == pytest.approx(d_core, rel=0.03)


def test_reset_and_pause(ros):
    sw = make(ros, real_time_factor=2.0)
    n = ros.node("client")
    pub = field_publisher(ros, n)
    pub.publish(Vector3(x=0.0, y=0.01, z=0.0))     # turns the swimmer
    assert ros.spin_until(lambda: sw.stats["commands"] == 1)
    t_cmd = sw.sim_ns
    assert ros.spin_until(lambda: sw.sim_ns > t_cmd + 0.1e9)
    assert abs(sw.stepper.y[2]) > 0.1
    pause = n.create_client(SetBool, names.PAUSE)
    r = call(ros, pause, SetBool.Request(data=True))
    assert r.success
    t_paused, y_paused = sw.sim_ns, sw.stepper.y.copy()
    ros.spin_for(0.3)
    assert sw.sim_ns == t_paused and np.array_equal(sw.stepper.y, y_paused)
    r = call(ros, pause, SetBool.Request(data=False))
    ros.spin_until(lambda: sw.sim_ns > t_paused + 0.05e9)
    assert sw.sim_ns > t_paused
    reset = n.create_client(Trigger, names.RESET)
    assert call(ros, pause, SetBool.Request(data=True)).success   # so the field cannot act
    t_before = sw.sim_ns
    r = call(ros, reset, Trigger.Request())
    assert r.success
    assert sw.sim_ns >= t_before                  # time is never set back
    y = sw.stepper.y
    assert y[0] == 0.0 and y[1] == 0.0 and np.all(y[2:] == 0.0)
    assert sw.stats["resets"] == 1
    assert call(ros, pause, SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: sw.sim_ns > t_before)


def test_start_paused_waits_for_resume(ros):
    """start_paused holds simulated time at 0 (so a recorder can subscribe
    first, as the demo does) until /mml/pause false."""
    sw = make(ros, start_paused=True, real_time_factor=2.0)
    n = ros.node("client")
    ros.spin_for(0.3)
    assert sw.paused and sw.sim_ns == 0
    pause = n.create_client(SetBool, names.PAUSE)
    assert call(ros, pause, SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: sw.sim_ns > 0.05e9)


def test_bad_field_commands_change_nothing(ros):
    sw = make(ros, b_max_t=0.02)
    diags = Listener(ros, names.DIAGNOSTICS, DiagnosticArray, qos.DIAGNOSTICS)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: sw.stats["commands"] == 1)
    for bad in (Vector3(x=math.nan, y=0.0, z=0.0), Vector3(x=0.0, y=math.inf, z=0.0)):
        pub.publish(bad)
    assert ros.spin_until(lambda: sw.stats["commands"] == 3)
    assert np.allclose(sw.B, [0.01, 0.0]) and sw.stats["rejected_nonfinite"] == 2
    pub.publish(Vector3(x=0.03, y=0.04, z=0.0))          # |B| = 0.05 > 0.02
    assert ros.spin_until(lambda: sw.stats["commands"] == 4)
    assert np.allclose(sw.B, [0.012, 0.016]) and sw.stats["clamped"] == 1
    pub.publish(Vector3(x=0.0, y=0.01, z=0.5))
    assert ros.spin_until(lambda: sw.stats["commands"] == 5)
    assert np.allclose(sw.B, [0.0, 0.01]) and sw.stats["z_ignored"] == 1
    assert ros.spin_until(lambda: any(
        {kv.key: kv.value for kv in d.status[0].values}.get("rejected_nonfinite") == "2"
        for d in diags.msgs), 5)
    assert np.all(np.isfinite(sw.stepper.y))


def test_parameter_updates_validated(ros):
    sw = make(ros)
    n = ros.node("param_client")
    cli = n.create_client(SetParameters, "/swimmer/set_parameters")

    def set_(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return call(ros, cli, req).results[0]

    r = set_("real_time_factor", -3.0)
    assert not r.successful and "real_time_factor" in r.reason
    assert sw.rtf == 1.0
    r = set_("preset", "two_link")
    assert not r.successful                     # structural: read-only
    r = set_("b_max_t", math.nan)
    assert not r.successful
    r = set_("real_time_factor", 3.0)
    assert r.successful and sw.rtf == 3.0
    with pytest.raises(Exception):
        SwimmerNode(context=ros.context, parameter_overrides=[Parameter("n_tail", value=0)])


def test_watchdog_zeroes_the_field(ros):
    sw = make(ros, field_timeout_s=0.2)
    diags = Listener(ros, names.DIAGNOSTICS, DiagnosticArray, qos.DIAGNOSTICS)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.01, z=0.0))
    assert ros.spin_until(lambda: sw.stats["commands"] == 1)
    assert ros.spin_until(lambda: sw.watchdog, 2.0)
    assert np.all(sw.B == 0.0) and sw.stats["watchdog_trips"] == 1
    assert ros.spin_until(lambda: any("watchdog" in d.status[0].message for d in diags.msgs), 3)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: not sw.watchdog)
    assert np.allclose(sw.B, [0.01, 0.0])


def test_solver_failure_resets_and_pauses(ros):
    sw = make(ros)
    original = sw.stepper.advance_to
    calls = {"n": 0}

    def failing(t, B):
        calls["n"] += 1
        if calls["n"] == 5:
            raise SolverError("step size underflow (injected)")
        return original(t, B)

    sw.stepper.advance_to = failing
    diags = Listener(ros, names.DIAGNOSTICS, DiagnosticArray, qos.DIAGNOSTICS)
    assert ros.spin_until(lambda: sw.paused, 5)
    assert sw.stats["solver_failures"] == 1
    assert ros.spin_until(lambda: any(d.status[0].level == b"\x02" for d in diags.msgs), 3)
    # the node is alive and resumes on request
    sw.paused = False
    sw._sync_clock()
    t = sw.sim_ns
    assert ros.spin_until(lambda: sw.sim_ns > t)
