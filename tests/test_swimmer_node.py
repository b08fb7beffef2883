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
from mml_msgs_py.codecs import time_to_ns
from mml_sim.fields import Oscillating
from mml_sim.model import ChainModel, integrate
from mml_sim.model.analysis import cycle_stats
from mml_sim.model.params import table1
from mml_sim.model.integrate import SolverError
from mml_sim.swimmer_node import SwimmerNode
from mml_sim.model.rigid import rigid_resistance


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
    assert ros.spin_until(lambda: np.allclose(sw.rig.sim.field, [0.01, 0.0]))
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
    sw.rig.sim.input_log = []
    odom = Listener(ros, names.HEAD_ODOM, Odometry)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    # the field acts from the command's receive instant; before it the field
    # is zero and the straight swimmer at rest, at its initial angle
    assert ros.spin_until(lambda: any(k == "hold" for _, k, _ in sw.rig.sim.input_log), 10)
    t0, a0 = next(t for t, k, _ in sw.rig.sim.input_log if k == "hold") * 1e-9, 0.5
    assert ros.spin_until(lambda: sw.sim_ns * 1e-9 > t0 + 0.06, 10)
    t1, a1 = sw.sim_ns * 1e-9, float(sw.rig.sim.stepper.y[2:].mean())
    # the listener has caught up with that instant (it shares the executor)
    assert ros.spin_until(lambda: odom.msgs and time_to_ns(odom.msgs[-1].header.stamp) * 1e-9
                          >= t1 - 0.02, 30)
    p = table1()
    D = rigid_resistance(p)            # the straight body about x_1 (test_forces)
    k = np.sum(p.magnetization * p.lengths) * 0.01 / (D[2, 2] - D[1, 2] ** 2 / D[1, 1])
    expected = 2 * math.atan(math.tan(a0 / 2) * math.exp(-k * (t1 - t0)))
    assert a1 == pytest.approx(expected, rel=0.05)
    yaws = [odometry_to_np(m)["yaw"] for m in odom.msgs[-10:]]
    assert all(np.diff(yaws) <= 1e-9)        # monotonically into the field
    assert yaws[-1] < 0.5


def test_fidelity_against_the_offline_core(ros):
    """Lockstep, open loop: the generator sends eq. 11 (8 Hz) as 100 Hz
    stamped samples; the node, at its default settings, gives the offline
    core fed the same samples (integrate at rtol 1e-9) to 0.3% of the
    drift per cycle and to 20 nm at every odometry stamp, and eq. 11's own
    drift (the continuous field) to 0.5%."""
    from mml_sim.fields import SampleTrack
    from lockstep_helpers import odom_arrays, run_until, start_rig
    T = 0.125
    batches = []

    def instrument(sw):                   # every batch the swimmer takes, from the first
        orig = sw.rig.sim.samples

        def keep(t, B, dB=None):
            batches.append((np.array(t), np.array(B), None if dB is None else np.array(dB)))
            return orig(t, B, dB)
        sw.rig.sim.samples = keep

    sw, gen, _, odom = start_rig(ros, t_end=12 * T + 0.05, mode="oscillating",
                                 swimmer={"publish_rate_hz": 40.0},   # a period: 5 samples
                                 before_resume=instrument)
    run_until(ros, sw, 12 * T + 0.05)
    assert ros.spin_until(lambda: odom and time_to_ns(odom[-1].header.stamp) >= 12 * T * 1e9, 10)
    t_ns, xy = odom_arrays(odom)
    assert np.array_equal(np.diff(t_ns[t_ns <= 12 * T * 1e9]), np.full(60, 25_000_000))  # none lost
    t = t_ns * 1e-9
    m = ChainModel(table1())
    track = SampleTrack()
    for b in batches:
        track.extend(*b)
    assert track.t_ns[0] == 0 and track.horizon_ns >= 12 * T * 1e9
    off = integrate(m, track, (0.0, t[-1]), t_eval=t, rtol=1e-9, atol=1e-11,
                    breakpoints=track.t[1:-1])
    assert np.abs(m.head_center(off.y)[:, 0] - xy[:, 0]).max() < 20e-9
    k = [int(np.argmin(np.abs(t - n * T))) for n in (6, 12)]
    assert np.allclose(t[k], [6 * T, 12 * T], atol=1e-9)
    d_node = (xy[k[1], 0] - xy[k[0], 0]) / 6
    d_off = (m.head_center(off.y)[k[1], 0] - m.head_center(off.y)[k[0], 0]) / 6
    assert d_node == pytest.approx(d_off, rel=3e-3)
    d_eq11 = cycle_stats(ChainModel(table1()), Oscillating(0.01, 0.01, 8.0)).steady
    assert d_node == pytest.approx(d_eq11, rel=5e-3)


def test_reset_and_pause(ros):
    sw = make(ros, real_time_factor=2.0)
    n = ros.node("client")
    pub = field_publisher(ros, n)
    pub.publish(Vector3(x=0.0, y=0.01, z=0.0))     # turns the swimmer
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    # from its receive instant (up to max_advance_s ahead when the node lags)
    assert ros.spin_until(lambda: np.allclose(sw.rig.sim.field, [0.0, 0.01]), 10)
    t_cmd = sw.sim_ns
    assert ros.spin_until(lambda: sw.sim_ns > t_cmd + 0.1e9)
    assert abs(sw.rig.sim.stepper.y[2]) > 0.1
    pause = n.create_client(SetBool, names.PAUSE)
    r = call(ros, pause, SetBool.Request(data=True))
    assert r.success
    t_paused, y_paused = sw.sim_ns, sw.rig.sim.stepper.y.copy()
    ros.spin_for(0.3)
    assert sw.sim_ns == t_paused and np.array_equal(sw.rig.sim.stepper.y, y_paused)
    r = call(ros, pause, SetBool.Request(data=False))
    ros.spin_until(lambda: sw.sim_ns > t_paused + 0.05e9)
    assert sw.sim_ns > t_paused
    reset = n.create_client(Trigger, names.RESET)
    assert call(ros, pause, SetBool.Request(data=True)).success   # so the field cannot act
    t_before = sw.sim_ns
    r = call(ros, reset, Trigger.Request())
    assert r.success
    assert sw.sim_ns >= t_before                  # time is never set back
    y = sw.rig.sim.stepper.y
    assert y[0] == 0.0 and y[1] == 0.0 and np.all(y[2:] == 0.0)
    assert sw.rig.stats["resets"] == 1
    assert call(ros, pause, SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: sw.sim_ns > t_before)


def test_start_paused_waits_for_resume(ros):
    """start_paused holds simulated time at 0 (so a recorder can subscribe
    first, as the demo does) until /mml/pause false."""
    sw = make(ros, start_paused=True, real_time_factor=2.0)
    n = ros.node("client")
    ros.spin_for(0.3)
    assert sw.rig.paused and sw.sim_ns == 0
    pause = n.create_client(SetBool, names.PAUSE)
    assert call(ros, pause, SetBool.Request(data=False)).success
    assert ros.spin_until(lambda: sw.sim_ns > 0.05e9)


def test_bad_field_commands_change_nothing(ros):
    sw = make(ros, b_max_t=0.02)
    diags = Listener(ros, names.DIAGNOSTICS, DiagnosticArray, qos.DIAGNOSTICS)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    assert ros.spin_until(lambda: np.allclose(sw.rig.sim.field, [0.01, 0.0]))
    for bad in (Vector3(x=math.nan, y=0.0, z=0.0), Vector3(x=0.0, y=math.inf, z=0.0)):
        pub.publish(bad)
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 3)
    ros.spin_for(0.05)                    # two ticks: nothing pending may act
    assert np.allclose(sw.rig.sim.field, [0.01, 0.0]) and sw.rig.stats["rejected_nonfinite"] == 2
    pub.publish(Vector3(x=0.03, y=0.04, z=0.0))          # |B| = 0.05 > 0.02
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 4)
    assert ros.spin_until(lambda: np.allclose(sw.rig.sim.field, [0.012, 0.016]))   # from its own instant
    assert sw.rig.stats["clamped"] == 1
    pub.publish(Vector3(x=0.0, y=0.01, z=0.5))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 5)
    assert ros.spin_until(lambda: np.allclose(sw.rig.sim.field, [0.0, 0.01]))
    assert sw.rig.stats["z_ignored"] == 1
    assert ros.spin_until(lambda: any(
        {kv.key: kv.value for kv in d.status[0].values}.get("rejected_nonfinite") == "2"
        for d in diags.msgs), 5)
    assert np.all(np.isfinite(sw.rig.sim.stepper.y))


def test_parameter_updates_validated(ros):
    sw = make(ros)
    n = ros.node("param_client")
    cli = n.create_client(SetParameters, "/swimmer/set_parameters")

    def set_(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return call(ros, cli, req).results[0]

    r = set_("real_time_factor", -3.0)
    assert not r.successful and "real_time_factor" in r.reason
    assert sw.cfg.real_time_factor == 1.0
    r = set_("preset", "two_link")
    assert not r.successful                     # structural: read-only
    r = set_("b_max_t", math.nan)
    assert not r.successful
    r = set_("real_time_factor", 3.0)
    assert r.successful and sw.cfg.real_time_factor == 3.0
    with pytest.raises(Exception):
        SwimmerNode(context=ros.context, parameter_overrides=[Parameter("n_tail", value=0)])


def test_watchdog_zeroes_the_field(ros):
    sw = make(ros, field_timeout_s=0.2)
    diags = Listener(ros, names.DIAGNOSTICS, DiagnosticArray, qos.DIAGNOSTICS)
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.01, z=0.0))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    assert ros.spin_until(lambda: sw.rig.watchdog, 2.0)
    assert np.all(sw.rig.sim.field == 0.0) and sw.rig.stats["watchdog_trips"] == 1
    assert ros.spin_until(lambda: any("watchdog" in d.status[0].message for d in diags.msgs), 3)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    assert ros.spin_until(lambda: not sw.rig.watchdog)
    assert ros.spin_until(lambda: np.allclose(sw.rig.sim.field, [0.01, 0.0]))


def test_solver_failure_resets_and_pauses(ros):
    sw = make(ros)
    original = sw.rig.sim.stepper.advance_to
    calls = {"n": 0}

    def failing(t, B, **kw):
        calls["n"] += 1
        if calls["n"] == 5:
            raise SolverError("step size underflow (injected)")
        return original(t, B, **kw)

    sw.rig.sim.stepper.advance_to = failing
    pub = field_publisher(ros)
    pub.publish(Vector3(x=0.01, y=0.0, z=0.0))
    diags = Listener(ros, names.DIAGNOSTICS, DiagnosticArray, qos.DIAGNOSTICS)
    assert ros.spin_until(lambda: sw.rig.paused, 5)
    assert sw.rig.stats["solver_failures"] == 1
    assert ros.spin_until(lambda: any(d.status[0].level == b"\x02" for d in diags.msgs), 3)
    # the node is alive and resumes on request
    sw.rig.paused = False
    sw.rig.sync_clock()
    t = sw.sim_ns
    assert ros.spin_until(lambda: sw.sim_ns > t)
