"""Helpers of the lockstep tests: the rig's nodes in one executor, started
paused, resumed once every node has matched (as the demo does)."""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter

from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.field_generator_node import FieldGeneratorNode
from mml_msgs_py import names, qos
from mml_msgs_py.convert import odometry_to_np
from mml_msgs_py.codecs import time_to_ns
from mml_sim.swimmer_node import SwimmerNode

SQUARE_UM = np.array([[105, 0], [105, 100], [5, 100], [5, 0]], dtype=float)


def params(d: dict) -> list:
    return [Parameter(k, value=v) for k, v in d.items()]


def call(ros, client, req, timeout=10.0):
    assert ros.spin_until(client.service_is_ready, timeout)
    fut = client.call_async(req)
    assert ros.spin_until(fut.done, timeout)
    return fut.result()


def start_rig(ros, *, t_end: float, mode: str = "steer", waypoints=SQUARE_UM * 1e-6,
              swimmer=None, generator=None, controller=True, before_resume=None,
              namespace: str | None = None, controller_params=None, wait_for=None):
    """Swimmer (lockstep, paused until all match), generator (lockstep) and,
    for steer mode, the controller; a probe records the odometry;
    ``before_resume(swimmer)`` runs just before the swimmer is resumed.
    ``namespace``: every node of the rig in it (as ``-r __ns:=...``);
    ``waypoints=None`` starts the controller without any; ``wait_for(sw,
    gen, ctl)``: a condition spun for before the swimmer resumes.
    Returns (swimmer, generator, controller or None, odometry list)."""
    ns = {"namespace": namespace} if namespace else {}
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=params({
        "clock_mode": "lockstep", "real_time_factor": 1000.0, "publish_rate_hz": 50.0,
        "marker_rate_hz": 0.0, "start_paused": True, "run_until_s": float(t_end),
        **(swimmer or {})}), **ns))
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=params({
        "mode": mode, "clock_mode": "lockstep", "ack_timeout_s": 30.0, **(generator or {})}), **ns))
    ctl = None
    if controller and mode == "steer":
        wp = {} if waypoints is None else {
            "waypoints": [float(v) for v in np.asarray(waypoints).reshape(-1)]}
        ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=params({
            **wp, "feedback_timeout_s": 30.0, **(controller_params or {})}), **ns))
    odom = []
    probe = ros.node("probe", **ns)
    probe.create_subscription(Odometry, names.HEAD_ODOM, odom.append, qos.STATE)
    # odometry readers: the probe, the controller, a coil model's generator
    want_odom = (2 if ctl is not None else 1) + \
        (1 if (generator or {}).get("coil_model", "ideal") != "ideal" else 0)
    # connected as mml-wait sees it (the nodes' statuses), then resumed
    from mml_field_controller.client import RigNavigator
    nav = RigNavigator(node=probe, spin=lambda dt: ros.spin_for(dt))
    nav.wait_for_rig(20.0, controller=ctl is not None, odometry_readers=want_odom)
    if wait_for is not None:
        assert ros.spin_until(lambda: wait_for(sw, gen, ctl), 20)
    if before_resume is not None:
        before_resume(sw)                  # e.g. instrument the swimmer before t = 0
    nav.resume()
    return sw, gen, ctl, odom


def run_until(ros, sw, t_end: float, timeout: float = 300.0) -> None:
    end = int(round(t_end * 1e9))
    assert ros.spin_until(lambda: sw.sim_ns >= end, timeout), \
        f"simulated time stuck at {sw.sim_ns * 1e-9:.3f} s"


def odom_arrays(odom):
    t = np.array([time_to_ns(m.header.stamp) for m in odom], dtype=np.int64)
    xy = np.array([odometry_to_np(m)["xy"] for m in odom]).reshape(-1, 2)
    return t, xy


def assert_equals_offline(odom, waypoints, t_end: float, camera=None, ros=None,
                          law: str | None = None, **rig) -> None:
    """The rig's recorded odometry is the offline loop's (loop.simulate,
    the same cores and law in one process) at every stamp, to 1e-9 m."""
    from mml_field_controller.loop import simulate
    from mml_sim.model import ChainModel
    from mml_sim.model.params import table1
    from mml_field_controller.guidance import GuidanceSettings
    model = ChainModel(table1())
    g = None if law is None else GuidanceSettings.for_rig(model.params, 8.0, law=law)
    off = simulate(model, waypoints, g, t_end=t_end, stop_when_done=False, camera=camera, **rig)
    if ros is not None:
        assert ros.spin_until(lambda: len(odom) >= len(off["odom"]) - 1, 10)
    t, xy = odom_arrays(odom)
    ot = np.array([o[0] for o in off["odom"]])
    oxy = np.array([o[1] for o in off["odom"]])
    n = min(len(t), len(ot))
    assert n > 300 and np.array_equal(t[:n], ot[:n])
    assert np.abs(xy[:n] - oxy[:n]).max() <= 1e-9
