"""The physics beyond the paper in the swimmer node (issue 14): its
hydrodynamics (hydro, walls), a field gradient, and more swimmers under the
same field on their own namespaced topics.  Each run is a paused node
stepped by /mml/step and compared bit for bit with the offline rig on the
same model: the node adds no physics of its own."""

import json

import numpy as np
import pytest
from geometry_msgs.msg import Vector3
from nav_msgs.msg import Odometry
from std_msgs.msg import String
from std_srvs.srv import Trigger

from lockstep_helpers import call, params
from mml_msgs_py import names, qos
from mml_msgs_py.convert import odometry_to_np
from mml_msgs_py.codecs import time_to_ns
from mml_sim import rig
from mml_sim.model.medium import build
from mml_sim.model.params import multilayer, table1
from mml_sim.swimmer_node import SwimmerNode

B = (0.01, 0.005)


def _stepped(ros, steps=2, step_s=0.05, **extra):
    """A paused node, one field command, ``steps`` /mml/step calls."""
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params(
        {"start_paused": True, "step_s": step_s, "marker_rate_hz": 0.0,
         "field_timeout_s": 3600.0, **extra})))
    n = ros.node("harness")
    pub = n.create_publisher(Vector3, names.FIELD, qos.COMMAND)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(Vector3(x=B[0], y=B[1], z=0.0))
    assert ros.spin_until(lambda: sw.rig.stats["commands"] == 1)
    step = n.create_client(Trigger, names.STEP)
    ns = int(round(step_s * 1e9))
    for k in range(1, steps + 1):
        assert call(ros, step, Trigger.Request()).success
        assert ros.spin_until(lambda: sw.sim_ns == k * ns, 60)
    return sw, n, steps * ns


def _offline(model, t_ns, y0=None, method="radau", gradient=None):
    ref = rig.SwimmerSim(model, y0, publish_period_ns=10_000_000, method=method,
                         gradient_t_per_m=gradient)
    ref.command(0, list(B))
    ref.advance(t_ns // 2)
    ref.advance(t_ns)
    return ref.stepper.y


def test_more_swimmers_under_one_field_on_their_own_topics(ros):
    """swimmers:=[b=multilayer@0,60]: a second design, started 60 um up,
    follows the same field; its odometry and latched design come on b/...;
    both match the offline rig bit for bit, and the two designs part."""
    got = []
    design = []
    probe = ros.node("probe")
    probe.create_subscription(Odometry, f"b/{names.HEAD_ODOM}", got.append, qos.STATE)
    probe.create_subscription(String, f"b/{names.DESIGN}", design.append, qos.LATCHED)
    sw, _, t = _stepped(ros, swimmers=["b=multilayer@0,60"])
    assert ros.spin_until(lambda: got and time_to_ns(got[-1].header.stamp) == t and design, 10)
    ps = sw.rig.swimmers.members[0]
    a = _offline(build(table1()), t)
    m = build(multilayer())
    assert ps.pose == pytest.approx((0.0, 60e-6, 0.0), abs=1e-18)
    b = _offline(m, t, m.straight_state(*ps.pose))
    assert np.array_equal(sw.rig.sim.stepper.y, a) and np.array_equal(ps.sim.stepper.y, b)
    assert odometry_to_np(got[-1])["xy"] == pytest.approx(m.head_center(b), abs=1e-12)
    assert json.loads(design[-1].data)["name"] == "multilayer"
    assert abs(b[1] - 60e-6 - a[1]) > 1e-7         # different designs, different paths


@pytest.mark.parametrize("entry, msg", [("1b=table1", "NAME=DESIGN"),
                                        ("b=table1@x,y", "x,y"),
                                        ("b=nosuch", "preset")])
def test_a_bad_swimmers_entry_is_refused_at_start(ros, entry, msg):
    with pytest.raises(ValueError, match=msg):
        SwimmerNode(context=ros.context, parameter_overrides=params({"swimmers": [entry]}))


def test_the_node_swims_along_a_side_wall_as_offline(ros):
    """hydro:=wall side_wall:=true: the position-dependent drag in the node
    is the offline model's, bit for bit, and differs from free space."""
    sw, _, t = _stepped(ros, hydro="wall", side_wall=True, side_wall_y_m=-45e-6)
    y = _offline(build(table1(), "wall", side_wall_y_m=-45e-6), t)
    assert np.array_equal(sw.rig.sim.stepper.y, y)
    assert not np.array_equal(y, _offline(build(table1()), t))


def test_a_field_gradient_in_the_node(ros):
    """gradient_axial_t_per_m: each segment feels B + G x and the gradient
    force; the node keeps its integrator (Radau IIA by default, its numpy
    attempt with the spatial forces) and matches it offline, bit for bit."""
    sw, _, t = _stepped(ros, gradient_axial_t_per_m=50.0)
    G = np.array([[50.0, 0.0], [0.0, -50.0]])
    assert sw.rig.sim.stepper.method == "radau"
    y = _offline(build(table1()), t, gradient=G)
    assert np.array_equal(sw.rig.sim.stepper.y, y)
    assert np.abs(y - _offline(build(table1()), t)).max() > 1e-9


def test_the_node_runs_the_hydrodynamic_interactions(ros):
    """hydro:=stokeslet (coarse: 2 points per segment): the dense model on the
    node's stepper, as offline, bit for bit."""
    sw, _, t = _stepped(ros, steps=2, step_s=0.01, hydro="stokeslet",
                        stokeslet_points_per_segment=2)
    y = _offline(build(table1(), "stokeslet", points_per_segment=2, head_points=24), t)
    assert np.array_equal(sw.rig.sim.stepper.y, y)


def test_more_swimmers_under_stokeslets_swim_in_one_flow(ros):
    """hydro:=stokeslet with swimmers:=[b=table1@0,30]: the two are one
    coupled system (hydro.StokesletGroup), as offline bit for bit; b's
    odometry is its part of the group's state; and the coupling shows: b
    does not move as it would alone."""
    from mml_sim.model.hydro import StokesletGroup
    got = []
    probe = ros.node("probe")
    probe.create_subscription(Odometry, f"b/{names.HEAD_ODOM}", got.append, qos.STATE)
    sw, _, t = _stepped(ros, steps=2, step_s=0.01, hydro="stokeslet",
                        stokeslet_points_per_segment=2, swimmers=["b=table1@0,30"])
    assert sw.rig.swimmers.coupled and isinstance(sw.rig.swimmers.model, StokesletGroup)
    kw = dict(points_per_segment=2, head_points=24)
    a = build(table1(), "stokeslet", **kw)
    b = build(table1(), "stokeslet", mu=a.mu, **kw)
    g = StokesletGroup([a, b])
    pose = sw.rig.swimmers.members[0].pose
    Y = _offline(g, t, np.r_[a.straight_state(), b.straight_state(*pose)])
    assert np.array_equal(sw.rig.sim.stepper.y, Y)
    assert ros.spin_until(lambda: got and time_to_ns(got[-1].header.stamp) == t, 10)
    assert odometry_to_np(got[-1])["xy"] == pytest.approx(b.head_center(g.split(Y)[1]),
                                                          abs=1e-15)
    alone = _offline(b, t, b.straight_state(*pose))
    assert np.abs(g.split(Y)[1][:2] - alone[:2]).max() > 1e-10
