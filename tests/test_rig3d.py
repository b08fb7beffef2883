"""The swimmer in space in the rig (issue 29, item 5 in part): the swimmer
node with ``dims:=3`` integrates the 3D chain (model.chain3d), takes the
field's z, and publishes full 3D odometry and segment poses; the node adds
no physics of its own (bit for bit the offline rig), and in a field in the
plane it swims as the planar node does."""

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, Vector3
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from lockstep_helpers import call, params
from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry_3d, odometry_3d_to_np
from mml_sim import rig
from mml_sim.model.chain3d import Chain3D
from mml_sim.model.params import table1
from mml_sim.rig.config import SwimmerConfig
from mml_sim.rig.swimmer import SwimmerRig
from mml_sim.swimmer_node import SwimmerNode


def _stepped(ros, B, steps=3, step_s=0.05, **extra):
    """A paused node, one field command B (3 components), ``steps``
    /mml/step calls; the odometry and segment poses it published."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"start_paused": True, "step_s": step_s, "marker_rate_hz": 0.0,
         "field_timeout_s": 3600.0, **extra})))
    n = ros.node("harness")
    odom, segs = [], []
    n.create_subscription(Odometry, names.HEAD_ODOM, odom.append, qos.STATE)
    n.create_subscription(PoseArray, names.SEGMENTS, segs.append, qos.STATE)
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(Vector3(x=B[0], y=B[1], z=B[2]))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    step = n.create_client(Trigger, names.STEP)
    ns = int(round(step_s * 1e9))
    for k in range(1, steps + 1):
        assert call(ros, step, Trigger.Request()).success
        assert ros.spin_until(lambda: sw.sim_ns == k * ns, 60)
    t_end = steps * ns

    def stamp(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
    # (the state at the end: published at 100 Hz of simulated time, the last at t_end)
    assert ros.spin_until(lambda: odom and segs and stamp(odom[-1]) == t_end and
                          stamp(segs[-1]) == t_end, 10)
    return sw, odom, segs, t_end


def test_the_node_in_space_takes_the_fields_z_and_publishes_3d(ros):
    """dims:=3: a field with a z component turns the swimmer out of the
    plane; the odometry's pose and twist and the segment poses are the 3D
    model's state (the offline rig's, bit for bit); z is not counted as
    ignored."""
    B = (0.01, 0.004, 0.006)
    sw, odom, segs, t = _stepped(ros, B, dims=3)
    ref = rig.SwimmerSim(Chain3D(table1()), publish_period_ns=10_000_000)
    ref.command(0, list(B))
    ref.advance(t // 3)
    ref.advance(2 * t // 3)
    ref.advance(t)
    y = ref.stepper.y
    assert np.array_equal(sw.rig.sim.stepper.y, y)
    assert sw.rig.stats["z_ignored"] == 0
    m = Chain3D(table1())
    last = odometry_3d_to_np(odom[-1])
    assert np.allclose(last["position"], m.head_center(y), rtol=0, atol=1e-15)
    assert last["position"][2] < -1e-7                 # out of the plane
    q_head = m.segment_quaternions(y)[0]
    assert abs(abs(last["q"] @ q_head) - 1) < 1e-12
    assert abs(np.linalg.norm(last["w_world"])) > 0
    poses = segs[-1].poses
    assert len(poses) == m.params.n_segments
    starts = m.segment_starts(y)
    for k, p in enumerate(poses):
        assert np.allclose([p.position.x, p.position.y, p.position.z], starts[k], atol=1e-15)
    assert any(abs(p.orientation.x) + abs(p.orientation.y) > 1e-3 for p in poses)


def test_in_the_plane_the_node_in_space_swims_as_the_planar_model(ros):
    """A field in the plane: dims:=3 reaches the head position of the planar
    model fed the same command through the same rig (the 3D core against the
    planar one, both at rtol 1e-4: within 1e-4 of the distance swum), with
    the pose in the plane."""
    from mml_sim.model import ChainModel
    B = (0.01, 0.005, 0.0)
    s3, o3, _, t = _stepped(ros, B, dims=3)
    ref = rig.SwimmerSim(ChainModel(table1()), publish_period_ns=10_000_000)
    ref.command(0, list(B[:2]))
    for k in (1, 2, 3):
        ref.advance(k * t // 3)
    p2 = ChainModel(table1()).head_center(ref.stepper.y)
    p3 = odometry_3d_to_np(o3[-1])["position"]
    moved = np.linalg.norm(p2 - ChainModel(table1()).head_center(ref.y0))
    assert moved > 1e-6
    assert np.linalg.norm(p3[:2] - p2) < 1e-4 * moved
    assert p3[2] == 0.0


@pytest.mark.parametrize("extra, word", [
    ({"hydro": "wall", "wall_height_m": 1e-5}, "hydro wall"),
    ({"gradient_axial_t_per_m": 5.0}, "gradient"),
    ({"swimmers": ["b=table1@0,60"]}, "further swimmers"),
    ({"camera_rate_hz": 30.0}, "camera")])
def test_the_swimmer_in_space_refuses_what_it_has_not(extra, word):
    """dims 3 runs free-space RFT with the ground truth: anything else is a
    clear error at start, naming it."""
    with pytest.raises(ValueError, match=word):
        SwimmerRig(SwimmerConfig(dims=3, **extra))


def test_odometry_in_space_round_trips():
    """make_odometry_3d / odometry_3d_to_np: the pose, and the world-frame
    velocities through the child frame and back."""
    rng = np.random.default_rng(5)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    v, w, x = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    back = odometry_3d_to_np(make_odometry_3d(x, q, v, w))
    assert np.allclose(back["position"], x) and np.allclose(back["q"], q)
    assert np.allclose(back["v_world"], v, atol=1e-14)
    assert np.allclose(back["w_world"], w, atol=1e-14)


def test_a_conical_field_in_lockstep_moves_the_swimmer_in_space_as_offline(ros):
    """The generator's conical mode (B_axis along conical_axis, B_rot turning
    about it: a field in space) drives the swimmer's dims:=3 in lockstep:
    the node's state after 1 s is the offline lockstep loop's (the same
    swimmer, generator and samples) bit for bit, the swimmer moves along
    the axis and out of the plane, and the sampled field gives the
    continuous one's path to 1e-3 of the distance swum."""
    from lockstep_helpers import run_until, start_rig
    from mml_field_controller.config import GeneratorConfig
    from mml_field_controller.loop import LockstepLoop
    from mml_sim import fields
    from mml_sim.model.chain3d import simulate3d
    axis = [1.0, 0.0, 0.5]
    sw, gen, _, odom = start_rig(ros, t_end=1.0, mode="conical", swimmer={"dims": 3},
                                 generator={"conical_axis": axis})
    run_until(ros, sw, 1.0)
    m = Chain3D(table1())
    loop = LockstepLoop(m, SwimmerConfig(clock_mode="lockstep", dims=3, publish_rate_hz=50.0),
                        GeneratorConfig(mode="conical", clock_mode="lockstep",
                                        conical_axis=axis))
    loop.run(lambda *a: 0.0, int(1e9))
    y = loop.sim.stepper.y
    assert np.array_equal(sw.rig.sim.stepper.y, y)
    head = m.head_center(y)
    start = m.head_center(m.straight_state())
    moved = head - start
    n = np.array(axis) / np.linalg.norm(axis)
    assert moved @ n > 5e-6 and abs(head[2]) > 1e-6
    cont = simulate3d(m, fields.Conical(0.01, 0.01, 8.0, axis), m.straight_state(), (0.0, 1.0),
                      t_eval=[1.0], rtol=1e-7)
    assert np.linalg.norm(m.head_center(cont.y[:, -1]) - head) < 1e-3 * np.linalg.norm(moved)
    last = odometry_3d_to_np(odom[-1])
    assert last["position"][2] != 0.0


CLIMB_UM = np.array([[105, 0, 20], [105, 100, 40], [5, 100, 20], [5, 0, 10]], dtype=float)


def _closest_3d(t, heads, waypoints, period=0.125):
    """The period-averaged head's closest approach to each waypoint (m) and
    when, in the order they come."""
    from mml_sim.model.averages import sliding_means
    ta, avg = sliding_means(t, heads, period)
    out = []
    for w in waypoints:
        d = np.linalg.norm(avg - w, axis=1)
        k = int(np.argmin(d))
        out.append((float(d[k]), float(ta[k])))
    return out


def test_the_swimmer_in_space_is_steered_to_waypoints_in_space_offline():
    """Steering in space (mml_field_controller.elevation): the planar corner
    law on x-y and the elevation law on the height take the 3D swimmer round
    a square that climbs 20 um per 100 um leg and comes down again: every
    waypoint in order, the period-averaged head within the 5 um tolerance of
    each in space (measured 4.6, 2.8, 2.7, 4.4 um), and the same square
    mirrored below the plane mirrors the path (the model's symmetry; to
    1e-8 m, measured 1.7e-9)."""
    from mml_field_controller.loop import simulate
    m = Chain3D(table1())
    r = simulate(m, CLIMB_UM * 1e-6, t_end=120.0)
    assert [i for i, _, _ in r["reached"]] == [0, 1, 2, 3] and not r["skipped"]
    close = _closest_3d(r["t"], r["xy"], CLIMB_UM * 1e-6)
    assert all(d < 5e-6 for d, _ in close)
    assert [t for _, t in close] == sorted(t for _, t in close)
    assert r["xy"][:, 2].max() > 35e-6
    down = simulate(m, CLIMB_UM * [1, 1, -1] * 1e-6, t_end=120.0)
    n = min(len(r["xy"]), len(down["xy"]))
    # (to 1e-8 m: mirrored states round apart, and the adaptive steps follow)
    assert np.abs(down["xy"][:n, 2] + r["xy"][:n, 2]).max() < 1e-8
    assert np.abs(down["xy"][:n, :2] - r["xy"][:n, :2]).max() < 1e-8


def test_steering_in_space_through_the_rig_equals_the_offline_loop(ros):
    """The lockstep rig in space (swimmer, generator and controller dims:=3,
    waypoints with z): the node's path is the offline loop's, bit for bit,
    and reaches both waypoints of a climb and a turn in order."""
    from lockstep_helpers import run_until, start_rig
    from mml_field_controller.loop import simulate
    wp = np.array([[105, 0, 20], [105, 100, 40]]) * 1e-6
    m = Chain3D(table1())
    off = simulate(m, wp, t_end=40.0)
    assert [i for i, _, _ in off["reached"]] == [0, 1]
    t_end = float(off["t"][-1])
    sw, gen, ctl, odom = start_rig(ros, t_end=t_end, mode="steer", waypoints=wp,
                                   swimmer={"dims": 3}, generator={"dims": 3},
                                   controller_params={"dims": 3})
    run_until(ros, sw, t_end)
    assert ros.spin_until(lambda: ctl.core.state == "done", 30)
    assert [i for i, _, _ in ctl.core.guidance.reached] == [0, 1]
    ref = off["sim"].stepper.y
    assert np.array_equal(sw.rig.sim.stepper.y, ref)
