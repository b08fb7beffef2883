"""The rig's closed loop in lockstep, without ROS (no rclpy): one driver.

The swimmer (:class:`mml_sim.rig.SwimmerSim`) and the generator's lockstep
output (:class:`.coil.SampleEmitter`), built from the nodes' own
configurations (:class:`mml_sim.rig.config.SwimmerConfig`,
:class:`.config.GeneratorConfig`), wired the way the lockstep messages do
(docs/interfaces.md)::

    swimmer --odometry--> controller --stamped heading--> generator
    swimmer --frame--> generator --field samples--> swimmer

:class:`LockstepLoop` runs it; whoever answers the odometry -- the guidance
law (:func:`closed_loop`), a learning agent (:mod:`.learning`) -- gets each
odometry as the controller node reads it (the yaw through its quaternion)
and answers through the stamped heading's unit axis.  So the same scenario
run here and through ROS in lockstep gives the same head path, to the last
bit, and a study here is a study of the rig.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from mml_msgs_py.clock import seconds_to_ns
from mml_msgs_py.config import build
from mml_msgs_py.convert import axis_of_quaternion
from mml_msgs_py.geometry import (axis3_of_heading, heading3_of_axis, quaternion_to_yaw,
                                  yaw_through_message)
from mml_sim import rig
from mml_sim.rig.config import SwimmerConfig

from .config import GeneratorConfig
from .generator import make_coils, make_emitter
from .elevation import Elevation, ElevationSettings
from .guidance import Guidance, GuidanceSettings, check_waypoints

# the offline loop's rig: the nodes' defaults, in lockstep and steering
SWIMMER = SwimmerConfig(clock_mode="lockstep")
GENERATOR = GeneratorConfig(mode="steer", clock_mode="lockstep")


class LockstepLoop:
    """Swimmer and generator in lockstep; the odometry comes out to be
    answered (:meth:`next_odometry`, :meth:`answer`).

    ``t`` and ``xy``: the head at every state instant; ``odom``: every
    odometry as the controller saw it, (stamp_ns, head, yaw)."""

    def __init__(self, model, swimmer: SwimmerConfig = SWIMMER,
                 generator: GeneratorConfig = GENERATOR, *, camera=None, y0=None):
        self.swimmer_cfg, self.generator_cfg = swimmer, generator
        self.sim = rig.SwimmerSim(model, y0, rtol=swimmer.rtol,
                                  publish_period_ns=swimmer.publish_period_ns, camera=camera)
        self.coils = make_coils(generator)
        self.emitter = make_emitter(generator, self.coils)
        self._frames: collections.deque = collections.deque()
        self._pending: collections.deque = collections.deque()
        self.t, self.xy, self.odom = [], [], []
        self.axes: dict = {}       # in space: each odometry's head axis, by stamp
        self._consume(self.sim.outputs(force=True))
        self._consume([self.sim.frame()])

    def _consume(self, outs) -> None:
        for o in outs:
            if isinstance(o, rig.State):
                self.t.append(o.t_ns * 1e-9)
                self.xy.append(o.head)
                if o.odometry:
                    if o.head_q is not None:          # in space: the head's axis too
                        self.axes[o.t_ns] = axis_of_quaternion(o.head_q)
                    self._odometry(o.t_ns, o.head, o.yaw, o.head_q)
            elif isinstance(o, rig.Odometry):
                self._odometry(o.stamp_ns, o.head, o.yaw)
            elif isinstance(o, rig.Frame):
                self._frames.append(o)

    def _odometry(self, stamp_ns: int, head, yaw: float, q=None) -> None:
        # (the yaw as the controller reads it from the message's quaternion:
        # about z in the plane, the head's full orientation in space)
        read = yaw_through_message(yaw) if q is None else quaternion_to_yaw(*(float(c) for c in q))
        od = (stamp_ns, np.array(head, dtype=float), read)
        self.odom.append(od)
        self._pending.append(od)
        self.emitter.position(stamp_ns, head)   # (a coil model's generator reads it too)

    def answer(self, stamp_ns: int, heading: float, elevation: float = 0.0) -> None:
        """The controller's heading (rad; NaN = off; in space with its
        elevation) answering the odometry stamped ``stamp_ns``, through the
        stamped heading's unit axis."""
        self.emitter.heading(stamp_ns, *heading3_of_axis(*axis3_of_heading(heading, elevation)))

    def next_odometry(self, end_ns: int | None = None):
        """Run until an odometry is out to be answered (serving every frame
        whose answer is in); that odometry, or None at ``end_ns``."""
        while not self._pending:
            if end_ns is not None and self.sim.t_ns >= end_ns:
                return None
            while self._frames and self.emitter.ready(self._frames[0].odom_stamp_ns):
                f = self._frames.popleft()
                for batch in self.emitter.on_frame(f.t_ns, f.odom_stamp_ns):
                    self.sim.samples(*batch)
            if self._frames:
                raise RuntimeError("lockstep loop: a frame waits for an answer that never "
                                   "came (answer every odometry)")
            limit = self.sim.horizon_ns if end_ns is None else min(self.sim.horizon_ns, end_ns)
            self._consume(self.sim.advance(limit))
        return self._pending.popleft()

    def run(self, controller, end_ns: int, stop=lambda: False) -> None:
        """Answer every odometry with ``controller(stamp_ns, head, yaw) ->
        heading`` (or (heading, elevation) in space) until ``end_ns`` or
        ``stop()``."""
        while not stop():
            od = self.next_odometry(end_ns)
            if od is None:
                return
            h = controller(*od)
            if isinstance(h, tuple):                  # (heading, elevation): in space
                self.answer(od[0], *h)
            else:
                self.answer(od[0], h)

    def result(self) -> dict:
        return {"t": np.array(self.t), "xy": np.array(self.xy).reshape(len(self.t), -1),
                "odom": self.odom,
                "sim": self.sim, "coils": self.coils}


def make_planner(model, generator: GeneratorConfig, guidance: GuidanceSettings, mpc=None):
    """The mpc law's planner for this rig (latency = the generator's lead)."""
    from .mpc import MPC, MPCSettings
    mpc = MPCSettings(latency_s=generator.lead_s, tolerance_m=guidance.tolerance_m) \
        if mpc is None else mpc
    return MPC(model, generator.b_par_t, generator.b_perp_t, generator.frequency_hz,
               guidance.turn_rate_rad_s, mpc)


def closed_loop(model, waypoints, guidance: GuidanceSettings | None = None,
                swimmer: SwimmerConfig = SWIMMER, generator: GeneratorConfig = GENERATOR, *,
                t_end: float = 200.0, camera=None, y0=None, stop_when_done: bool = True,
                mpc=None, hold_s: float = 0.0, told=None) -> dict:
    """Run swimmer, generator (steer) and the guidance law in lockstep to
    ``t_end`` (s of simulated time), or until the last waypoint is done.

    Returns dict(t (K,) s and xy (K, 2) m: the head at every state
    instant; odom: (stamp_ns, xy, yaw) as the controller saw it; reached,
    skipped, guidance, sim, coils).  ``guidance`` None: derived from the
    swimmer and the frequency, as the controller node does.  With
    ``guidance.law == "mpc"`` the planner is built on ``model`` with the
    rig's field and latency (the generator's lead); ``mpc``: its settings.
    ``hold_s``: with ``stop_when_done``, go on this long after the last
    waypoint (the law holds station there).  ``told``: a model mismatch --
    the model the controller believes (its pivot offset, and mpc's
    planner), while ``model`` is the swimmer that swims (default: the same).
    """
    belief = model if told is None else told
    if guidance is None:
        guidance = GuidanceSettings.for_rig(belief.params, generator.frequency_hz)
    loop = LockstepLoop(model, swimmer, generator, camera=camera, y0=y0)
    g = Guidance(guidance)
    if guidance.law == "mpc":
        g.planner = make_planner(belief, generator, guidance, mpc)
    wp = np.asarray(waypoints, dtype=float)
    climb = None
    if wp.ndim == 2 and wp.shape[1] == 3:       # in space: the planar law + the climb
        if getattr(model, "dims", 2) != 3 or generator.dims != 3:
            raise ValueError("waypoints in space need the swimmer and the generator in space "
                             "(a 3D chain model, generator dims 3)")
        climb = Elevation(wp, loop.sim.body.head_center(loop.sim.stepper.y),
                          ElevationSettings(guidance.pivot_offset_m,
                                            period_s=1.0 / generator.frequency_hz))
        wp = wp[:, :2]
    g.set_waypoints(wp)

    def controller(stamp_ns, head, yaw):
        t = stamp_ns * 1e-9
        h = g.update(t, np.asarray(head)[:2], yaw)
        h = math.nan if h is None else h
        if climb is None:
            return h
        return h, climb.update(t, head, loop.axes.pop(stamp_ns), g.index)
    def stop():
        return stop_when_done and g.done and loop.sim.t_ns * 1e-9 >= g.done_t + hold_s
    loop.run(controller, seconds_to_ns(t_end), stop=stop)
    return {**loop.result(), "reached": list(g.reached), "skipped": list(g.skipped),
            "guidance": g}


def rig_configs(frequency_hz=8.0, b_par=0.01, b_perp=0.01, feedback_rate_hz=50.0, rtol=1e-4,
                **generator) -> tuple[SwimmerConfig, GeneratorConfig]:
    """The offline loop's swimmer and generator: the nodes' configurations
    with these values (``generator``: any further GeneratorConfig field)."""
    sw = build(SwimmerConfig, {**_fields(SWIMMER), "publish_rate_hz": feedback_rate_hz,
                               "rtol": rtol})
    gen = build(GeneratorConfig, {**_fields(GENERATOR), "frequency_hz": frequency_hz,
                                  "b_par_t": b_par, "b_perp_t": b_perp, **generator})
    return sw, gen


def _fields(cfg) -> dict:
    from dataclasses import fields
    return {f.name: getattr(cfg, f.name) for f in fields(cfg)}


def simulate(model, waypoints, guidance: GuidanceSettings | None = None, *,
             frequency_hz=8.0, b_par=0.01, b_perp=0.01, t_end=200.0,
             feedback_rate_hz=50.0, camera=None, rtol=1e-4, stop_when_done=True, y0=None,
             hold_s: float = 0.0, told=None, **generator):
    """Offline closed loop without ROS: the rig in lockstep (see
    :func:`closed_loop`; the same swimmer, generator and law as the nodes,
    so a ROS run in lockstep gives the same path).

    ``guidance`` None: derived from the swimmer and the frequency, as the
    controller node does (:meth:`GuidanceSettings.for_rig`) -- from ``told``
    when given (a model mismatch: the controller believes ``told``, the
    swimmer is ``model``).  ``y0``: the start state (default: straight
    along +x, head free end at the origin).
    Feedback is the ground truth at ``feedback_rate_hz`` or a
    ``mml_sim.model.tracking.Camera``; further keyword arguments are
    :class:`.config.GeneratorConfig` fields (sample_rate_hz, lead_s,
    batch_s, b_max_t, slew_rate_t_per_s, coil_model, stop_ramp_s).
    Waypoints (K, 3) steer in space (:mod:`.elevation`): ``model`` a 3D
    chain, the swimmer and the generator in space (``dims`` 3).
    """
    space = np.ndim(waypoints) == 2 and np.shape(waypoints)[1] == 3
    if space:
        generator.setdefault("dims", 3)
    sw, gen = rig_configs(frequency_hz, b_par, b_perp, feedback_rate_hz, rtol, **generator)
    if space:
        sw = build(SwimmerConfig, {**_fields(sw), "dims": 3})
    return closed_loop(model, waypoints, guidance, sw, gen, t_end=t_end, camera=camera,
                       stop_when_done=stop_when_done, y0=y0, hold_s=hold_s, told=told)


def plot(result: dict, waypoints, path, title: str = "guidance, offline (no ROS)"):
    """PNG of the head path against the waypoints."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    w = check_waypoints(waypoints)
    xy = result["xy"]
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(xy[:, 0] * 1e6, xy[:, 1] * 1e6, lw=0.5, color="0.6", label="head")
    ax.plot(w[:, 0] * 1e6, w[:, 1] * 1e6, "s", ms=9, mfc="none", mec="C3", label="waypoints")
    for i, t, miss in result["reached"]:
        ax.annotate(f"{i + 1}: {t:.0f} s", w[i] * 1e6, textcoords="offset points",
                    xytext=(6, 6), color="C3", fontsize=8)
    ax.set(xlabel="x (um)", ylabel="y (um)", aspect="equal", title=title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None):
    """python -m mml_field_controller.loop [--out guidance.png]: the square, offline."""
    import argparse
    from mml_sim.model import ChainModel
    from mml_sim.model.params import table1
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--out", default="guidance.png")
    ap.add_argument("--t-end", type=float, default=120.0)
    a = ap.parse_args(argv)
    wp = np.array([[105, 0], [105, 100], [5, 100], [5, 0]]) * 1e-6
    m = ChainModel(table1())
    r = simulate(m, wp, GuidanceSettings.for_rig(m.params, 8.0), t_end=a.t_end)
    for i, t, miss in r["reached"]:
        print(f"waypoint {i + 1}: reached at {t:.1f} s, {miss * 1e6:.2f} um")
    print(plot(r, wp, a.out))
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
