"""The rig's closed loop in lockstep, without ROS (no rclpy).

The swimmer (:class:`mml_sim.rig.SwimmerSim`), the generator's lockstep
output (:class:`.coil.SampleEmitter`) and the guidance law
(:class:`.guidance.Guidance`) are the objects the three nodes run; this
module wires them the way the lockstep messages do (docs/interfaces.md):

    swimmer --odometry--> controller --stamped heading--> generator
    swimmer --frame--> generator --field samples--> swimmer

and passes every number through the same conversions the messages apply
(a pose's yaw through its quaternion, a heading through its unit axis).  So
the same scenario run here and through ROS in lockstep gives the same head
path, to the last bit, and a study here is a study of the rig.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from mml_msgs_py.geometry import axis_of_heading, heading_of_axis, yaw_through_message
from mml_sim import rig

from .coil import CoilLimits, FieldSource, SampleEmitter, SourceSettings
from .guidance import Guidance, GuidanceSettings, check_waypoints


@dataclass(frozen=True)
class LoopSettings:
    """The rig's settings that shape a closed-loop run (the nodes' defaults)."""
    b_par_t: float = 0.01
    b_perp_t: float = 0.01
    frequency_hz: float = 8.0
    b_max_t: float = 0.05             # the generator's coil limit
    slew_rate_t_per_s: float = 100.0
    sample_rate_hz: float = 100.0     # generator samples (lockstep)
    lead_s: float = 0.16              # generator send-ahead = the loop's control latency
    batch_s: float = 0.04             # generator batch = the swimmer's frame spacing
    publish_rate_hz: float = 100.0    # swimmer state (and ground-truth odometry) rate
    rtol: float = 1e-4                # swimmer integrator tolerance
    stop_ramp_s: float = 2.0          # generator: a controller's "off" fades out over this
    coil_model: str = "ideal"         # generator: ideal, a coil-set preset or file (.coilsys)


def ns(seconds: float) -> int:
    """Seconds to the integer nanoseconds the nodes use."""
    return int(round(seconds * 1e9))


def make_emitter(mode: str, s: LoopSettings, t_max_s: float = 40.0, heading_rad: float = 0.0):
    """The generator's lockstep output for a mode with these settings."""
    src = FieldSource(SourceSettings(mode, s.b_par_t, s.b_perp_t, s.frequency_hz, t_max_s,
                                     heading_rad), stop_ramp_s=s.stop_ramp_s)
    if s.coil_model == "ideal":
        coils = CoilLimits(s.b_max_t, s.slew_rate_t_per_s)
    else:
        from .coilsys import CoilDriver, load_coilset
        coils = CoilDriver(load_coilset(s.coil_model))
    return SampleEmitter(src, coils,
                         sample_period_ns=ns(1.0 / s.sample_rate_hz), lead_ns=ns(s.lead_s),
                         batch_ns=ns(s.batch_s))


def make_planner(model, s: LoopSettings, guidance: GuidanceSettings, mpc=None):
    """The mpc law's planner for this rig (latency = the generator's lead)."""
    from .mpc import MPC, MPCSettings
    mpc = MPCSettings(latency_s=s.lead_s, tolerance_m=guidance.tolerance_m) if mpc is None \
        else mpc
    return MPC(model, s.b_par_t, s.b_perp_t, s.frequency_hz, guidance.turn_rate_rad_s, mpc)


def closed_loop(model, waypoints, guidance: GuidanceSettings | None = None,
                settings: LoopSettings = LoopSettings(), *, t_end: float = 200.0,
                camera=None, y0=None, stop_when_done: bool = True, mpc=None) -> dict:
    """Run swimmer, generator (steer) and controller in lockstep to ``t_end``
    (s of simulated time), or until the last waypoint is done.

    Returns dict(t (K,) s and xy (K, 2) m: the head at every state
    instant; odom: list of (stamp_ns, xy, yaw) as the controller saw it;
    reached, skipped, guidance, sim).  ``guidance`` None: derived from the
    swimmer and the frequency, as the controller node does.  With
    ``guidance.law == "mpc"`` the planner is built on ``model`` with the
    rig's field and latency (the generator's lead), as the node builds it
    from the rig's announcements; ``mpc``: its :class:`.mpc.MPCSettings`.
    """
    s = settings
    if guidance is None:
        guidance = GuidanceSettings.for_rig(model.params, s.frequency_hz)
    sim = rig.SwimmerSim(model, y0, rtol=s.rtol, publish_period_ns=ns(1.0 / s.publish_rate_hz),
                         camera=camera)
    em = make_emitter("steer", s)
    g = Guidance(guidance)
    if guidance.law == "mpc":
        g.planner = make_planner(model, s, guidance, mpc)
    g.set_waypoints(waypoints)
    frames: collections.deque = collections.deque()
    T, XY, odom = [], [], []

    def controller(stamp_ns: int, head, yaw: float) -> None:
        yaw = yaw_through_message(yaw)
        odom.append((stamp_ns, np.array(head, dtype=float), yaw))
        h = g.update(stamp_ns * 1e-9, head, yaw)
        theta = heading_of_axis(*axis_of_heading(math.nan if h is None else h))
        em.position(stamp_ns, head)        # (a coil model's generator reads the odometry too)
        em.heading(stamp_ns, theta)

    def consume(outs) -> None:
        for o in outs:
            if isinstance(o, rig.State):
                T.append(o.t_ns * 1e-9)
                XY.append(o.head)
                if o.odometry:
                    controller(o.t_ns, o.head, o.yaw)
            elif isinstance(o, rig.Odometry):
                controller(o.stamp_ns, o.head, o.yaw)
            elif isinstance(o, rig.Frame):
                frames.append(o)

    consume(sim.outputs(force=True))
    consume([sim.frame()])
    end = ns(t_end)
    while sim.t_ns < end and not (stop_when_done and g.done):
        while frames and em.ready(frames[0].odom_stamp_ns):
            f = frames.popleft()
            for batch in em.on_frame(f.t_ns, f.odom_stamp_ns):
                sim.samples(*batch)
        if frames:                       # cannot happen: the controller answers at once
            raise RuntimeError("lockstep loop: a frame waits for a heading that never came")
        consume(sim.advance(min(sim.horizon_ns, end)))
    return {"t": np.array(T), "xy": np.array(XY).reshape(-1, 2), "odom": odom,
            "reached": list(g.reached), "skipped": list(g.skipped), "guidance": g, "sim": sim,
            "coils": em.coils}


def simulate(model, waypoints, guidance: GuidanceSettings | None = None, *,
             frequency_hz=8.0, b_par=0.01, b_perp=0.01, t_end=200.0,
             feedback_rate_hz=50.0, camera=None, rtol=1e-4, stop_when_done=True, y0=None,
             **rig):
    """Offline closed loop without ROS: the rig in lockstep (see
    :func:`.loop.closed_loop`; the same swimmer, generator and law as the
    nodes, so a ROS run in lockstep gives the same path).

    ``guidance`` None: derived from the swimmer and the frequency, as the
    controller node does (:meth:`GuidanceSettings.for_rig`).  ``y0``: the
    start state (default: straight along +x, head free end at the origin).

    Returns dict(t, xy (head centre at each state instant), reached,
    skipped, guidance, ...).  Feedback is the ground truth at
    ``feedback_rate_hz`` or a ``mml_sim.model.tracking.Camera``; further
    keyword arguments are :class:`.loop.LoopSettings` fields
    (sample_rate_hz, lead_s, batch_s, b_max_t, slew_rate_t_per_s).
    """
    settings = LoopSettings(b_par_t=b_par, b_perp_t=b_perp, frequency_hz=frequency_hz,
                            publish_rate_hz=feedback_rate_hz, rtol=rtol, **rig)
    return closed_loop(model, waypoints, guidance, settings, t_end=t_end, camera=camera,
                       stop_when_done=stop_when_done, y0=y0)


def plot(result: dict, waypoints, path, title: str = "guidance, offline (no ROS)"):
    """PNG of the head path (and its cycle average) against the waypoints."""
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
    r = simulate(ChainModel(table1()), wp, GuidanceSettings(), t_end=a.t_end)
    for i, t, miss in r["reached"]:
        print(f"waypoint {i + 1}: reached at {t:.1f} s, {miss * 1e6:.2f} um")
    print(plot(r, wp, a.out))
    return 0


if __name__ == "__main__":
    import sys
    sys.exit(main())
