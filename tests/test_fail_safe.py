"""The safety rule's pieces, and the faults of a single node: paused is a
state, not an alarm; the swimmer's inputs watched in both clock modes; a
lost batch stops the loop; same-name swimmers; a law that misbehaves;
paths that are too long; the one field clamp; the watchdog that counts
only time it could listen."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Vector3
from nav_msgs.msg import Odometry, Path
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from lockstep_helpers import params
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.field_generator_node import FieldGeneratorNode
from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry
from mml_msgs_py.geometry import clamp_norm
from mml_msgs_py.codecs import ns_to_time, time_to_ns
from mml_msgs_py.status import read_status
from mml_msgs_py.watch import SequenceGaps, Watchdog
from mml_sim.swimmer_node import SwimmerNode


# ------------------------------------------------------------ the pieces
def test_watchdog_counts_only_time_it_could_listen():
    d = Watchdog(1.0, max_gap_s=0.2)
    assert not d.check(0.0)                      # never fed: not armed, never trips
    d.feed(0.0)
    for k in range(1, 10):
        assert not d.check(k * 0.1)
    assert d.check(1.05) and d.trips == 1          # 1 s of checks every 0.1 s
    assert d.feed(1.1) and not d.tripped           # back: says it recovered
    # the watcher itself stalled 5 s (one check after a long gap): not a trip
    d.feed(10.0)
    assert not d.check(15.0) and d.age == pytest.approx(0.2)


def test_sequence_gaps_per_writer():
    g = SequenceGaps()
    for s in (1, 2, 3, 5, 6):                   # one writer, message 4 lost
        g.note(s)
    assert g.lost == 1
    for s in (1, 2, 3):                         # a second writer joins: no loss
        g.note(s)
    g.note(9)                                  # the first writer: 7 and 8 lost
    assert g.lost == 3 and g.note(None) == 0
    g.note(8)                                  # ... 8 only late (out of order)
    assert g.lost == 2
    g.note(4)
    assert g.lost == 1


def test_the_one_field_clamp_keeps_direction_without_overflow():
    b, over = clamp_norm([1.7e308, 1.7e308], 0.05)
    assert over and np.allclose(b, [0.05 / math.sqrt(2)] * 2)
    rows, over = clamp_norm([[0.01, 0.0], [3.0, 4.0], [0.0, 0.0]], 0.05)
    assert list(over) == [False, True, False] and np.allclose(rows[1], [0.03, 0.04])


# ------------------------------------------------------------ the swimmer
def _status_log(ros, topic):
    log = []
    ros.node(f"st_{abs(hash(topic)) % 10**6}").create_subscription(
        DiagnosticStatus, topic, lambda m: log.append(read_status(m)), qos.LATCHED)
    return log


def test_paused_is_a_state_with_the_clock_held(ros):
    """Paused: the swimmer says so (OK), /clock goes on at its value (as
    Gazebo's), commands replace the held field without merge warnings;
    a steer generator and a controller call it paused, not gone."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"start_paused": True, "field_timeout_s": 0.3})))
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=params(
        {"mode": "steer", "use_sim_time": True, "clock_timeout_s": 0.3,
         "heading_timeout_s": 0.3})))
    ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=params(
        {"waypoints": [100e-6, 0.0], "feedback_timeout_s": 0.3, "use_sim_time": True})))
    st = _status_log(ros, names.SWIMMER_STATUS)
    clocks = []
    n = ros.node("probe")
    n.create_subscription(Clock, names.CLOCK, lambda m: clocks.append(time_to_ns(m.clock)),
                          qos.CLOCK)
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    for _ in range(50):
        pub.publish(Vector3(x=0.01))
        ros.spin_for(0.02)
    ros.spin_for(1.0)
    assert st and st[-1]["state"] == "paused" and st[-1]["level"] == 0
    assert len(clocks) >= 10 and set(clocks) == {0}         # held at its value
    assert sw.rig.stats["merged"] == 0 and sw.rig.stats["held_while_paused"] > 0
    assert not gen.core.faults, gen.core.faults                        # the clock stands, not gone
    assert not ctl.core.stale and ctl.core.level()[0] == 0


def test_wall_swimmer_watches_samples_too(ros):
    """One sample batch and nothing more (wall mode): zero field after the
    timeout (the watchdog covers samples, not only mml/field), ERROR; a
    batch after that is input again."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"field_timeout_s": 0.3})))
    n = ros.node("probe")
    pub = n.create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.LOCKSTEP)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)

    def batch(t0_ns):
        m = JointTrajectory(joint_names=list(names.FIELD_JOINTS))
        m.header.stamp = ns_to_time(t0_ns)
        m.points = [JointTrajectoryPoint(positions=[0.02, 0.0, 0.0])]
        return m
    pub.publish(batch(sw.sim_ns + 10_000_000))
    assert ros.spin_until(lambda: abs(sw.rig.sim.field[0] - 0.02) < 1e-12, 5)
    assert ros.spin_until(lambda: sw.rig.watchdog and np.all(sw.rig.sim.field == 0.0), 3)
    assert sw._state()[0] == 2
    pub.publish(batch(sw.sim_ns + 10_000_000))
    assert ros.spin_until(lambda: not sw.rig.watchdog and abs(sw.rig.sim.field[0] - 0.02) < 1e-12, 5)


def test_a_lost_batch_stops_the_lockstep_loop(ros):
    """A batch that never arrives (its samples missing between two
    batches): the swimmer stops there with the reason, never interpolates
    across the hole; a mis-stamped one far ahead is only refused."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"clock_mode": "lockstep", "real_time_factor": 1000.0})))
    n = ros.node("probe")
    pub = n.create_publisher(JointTrajectory, names.FIELD_SAMPLES, qos.LOCKSTEP)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)

    def batch(k0, k1):
        m = JointTrajectory(joint_names=list(names.FIELD_JOINTS))
        m.header.stamp = ns_to_time(k0 * 10_000_000)
        for k in range(k0, k1):
            p = JointTrajectoryPoint(positions=[0.01, 0.0, 0.0], velocities=[0.0, 0.0, 0.0])
            p.time_from_start.nanosec = (k - k0) * 10_000_000
            m.points.append(p)
        return m
    pub.publish(batch(0, 4))
    pub.publish(batch(4, 8))
    assert ros.spin_until(lambda: sw.sim_ns == 70_000_000, 5)
    pub.publish(batch(1000, 1004))                         # far ahead: refused, no harm
    assert ros.spin_until(lambda: sw.rig.stats["rejected_batches"] == 1, 5)
    assert not sw.rig.broken
    pub.publish(batch(12, 16))                             # 8..11 lost
    assert ros.spin_until(lambda: bool(sw.rig.broken), 5)
    assert "8" not in sw.rig.broken or "missing" in sw.rig.broken
    ros.spin_for(0.3)
    assert sw.sim_ns == 70_000_000 and sw._state()[:2] == (2, "stopped")


def test_two_swimmers_of_one_name_keep_one_clock(ros):
    """The same swimmer started twice (same name, same namespace): the
    older keeps /clock, the other says so and stops publishing it."""
    a = ros.add(SwimmerNode(context=ros.context))
    time.sleep(0.01)
    b = ros.add(SwimmerNode(context=ros.context))
    assert ros.spin_until(lambda: a.owns_clock and not b.owns_clock, 10)
    ros.spin_for(1.5)
    assert a.owns_clock and not b.owns_clock
    assert "older" in b.clock_owner


# ------------------------------------------------------------ the controller
def _odom(t_ns, x=5e-6):
    return make_odometry([x, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(t_ns))


def test_a_law_that_misbehaves_turns_the_field_off(ros, monkeypatch):
    """A law answering a string, a bool, or raising SystemExit or
    KeyboardInterrupt: field off, ERROR, the node lives on."""
    for law in ("string", "boolean", "exits", "interrupts"):
        ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=params(
            {"waypoints": [100e-6, 0.0], "law": f"python:law_examples.{law}"})))
        n = ros.node(f"p_{law}")
        pub = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
        assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
        for k in range(5):
            pub.publish(_odom(k * 10_000_000))
            ros.spin_for(0.02)
        assert ros.spin_until(lambda: ctl.core.law_errors >= 1, 5), law
        assert ctl.core.level()[0] == 2 and "field off" in ctl.core.law_error
        ros.executor.remove_node(ctl)
        ctl.destroy_node()
        ros.nodes.remove(ctl)


def test_a_law_module_that_hangs_at_import_is_refused(monkeypatch, tmp_path):
    import sys
    from mml_field_controller import policy
    (tmp_path / "slow_law.py").write_text("import time\ntime.sleep(30)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(policy, "LAW_IMPORT_TIMEOUT_S", 0.5)
    t0 = time.monotonic()
    assert "did not finish" in policy.check_law("python:slow_law.f")
    assert time.monotonic() - t0 < 5
    sys.modules.pop("slow_law", None)


def test_paths_and_run_time_changes_are_checked(ros):
    """A path longer than max_waypoints is refused at once (never slows the
    node); waypoints set to an empty list of any type stop; a run-time
    tolerance or workspace that would refuse the path in progress is
    itself refused; odometry stamped before the newest is refused."""
    ctl = ros.add(ControllerNode(context=ros.context))
    n = ros.node("probe")
    pp = n.create_publisher(Path, names.WAYPOINTS, qos.COMMAND)
    po = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    assert ros.spin_until(lambda: pp.get_subscription_count() > 0 and
                          po.get_subscription_count() > 0)
    big = Path()
    big.header.frame_id = "world"
    for k in range(60000):
        ps = PoseStamped()
        ps.pose.position.x = 1e-7 * k
        big.poses.append(ps)
    t0 = time.monotonic()
    pp.publish(big)
    assert ros.spin_until(lambda: ctl.core.rejected_paths == 1, 20)
    assert "max_waypoints" in ctl.core.last_rejection and time.monotonic() - t0 < 20
    assert ctl.set_parameters([Parameter("waypoints", value=[100e-6, 0.0, 100e-6, 100e-6])])[
        0].successful and ctl.core.state == "following"
    r = ctl.set_parameters([Parameter("tolerance_m", value=80e-6)])[0]
    assert not r.successful and "being followed" in r.reason
    r = ctl.set_parameters([Parameter("workspace_radius_m", value=50e-6)])[0]
    assert not r.successful and "being followed" in r.reason
    # what `ros2 param set /controller waypoints "[]"` sends: an empty array
    assert ctl.set_parameters([Parameter("waypoints", Parameter.Type.BOOL_ARRAY, [])])[
        0].successful
    assert ctl.core.state == "idle"
    po.publish(_odom(50_000_000))
    assert ros.spin_until(lambda: ctl.core.last_stamp_ns == 50_000_000, 5)
    po.publish(_odom(40_000_000))
    assert ros.spin_until(lambda: ctl.core.refused_odometry == 1, 5)


def test_a_lockstep_run_that_loses_nothing_reports_nothing_lost(ros):
    """The swimmer counts sample batches that never arrived from the
    writer's sequence numbers; batches the executor delivers and those the
    tick drains must both carry theirs, or the drained ones after an
    executor-delivered batch look lost (it reported ~1 in 20 batches lost
    on a loop that lost none, which stops on a real loss).  A 25 s steered
    loop: nothing lost, and none reported."""
    from lockstep_helpers import run_until, start_rig
    sw, gen, _, _ = start_rig(ros, t_end=25.0, mode="steer")
    run_until(ros, sw, 25.0)
    assert not sw.rig.broken and gen.core.published > 2000
    assert sw.rig.stats["lost_batches"] == 0
