"""The swimmers of one swimmer node (no rclpy): the node's own and the
further ones of its ``swimmers`` parameter, all under the same field --
each with a sim of its own (independent under RFT and walls), or, under
``hydro:=stokeslet``, members of one coupled group integrated together
(every swimmer moves the others through the fluid).  Built from the
node's configuration (:class:`.config.SwimmerConfig`), advanced together,
their outputs tagged with the swimmer's name ("" for the node's own)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mml_msgs_py.announcements import Design

from ..model.medium import build, describe
from ..model.rigid import pivot_offset
from ..model.tracking import Camera
from .config import SwimmerConfig
from .sim import Markers, State, SwimmerSim, body_state


@dataclass
class Member:
    """A further swimmer: its own sim (uncoupled), or (``sim`` None) member
    ``index`` of the coupled group the main sim integrates."""
    name: str
    params: object
    pose: tuple
    model: object
    index: int
    entry: str
    sim: SwimmerSim | None = None

    def initial_state(self):
        return self.model.straight_state(*self.pose)


def build_model(cfg: SwimmerConfig, p, mu=None):
    """The model of one swimmer for the configured hydrodynamics (and
    dimensions: ``dims`` 3 is the 3D chain, free space only)."""
    if cfg.dims == 3:
        bad = [why for why, on in (
            (f"hydro {cfg.hydro}", cfg.hydro != "rft"),
            ("a field gradient", cfg.gradient_axial_t_per_m or cfg.gradient_shear_t_per_m),
            ("flow_m_s", any(cfg.flow_m_s)), ("head_force_n", any(cfg.head_force_n)),
            ("further swimmers", any(cfg.swimmers)), ("integrator ros34pw2",
                                                     cfg.integrator != "radau"),
            ("a camera", cfg.camera_rate_hz > 0)) if on]
        if bad:
            raise ValueError("dims 3 (the swimmer in space) takes free-space RFT and the "
                             "ground truth only; not " + ", ".join(bad))
        from ..model.chain3d import Chain3D
        return Chain3D(p)
    return build(p, cfg.hydro,
                 wall_height_m=cfg.wall_height_m if cfg.wall_height_m > 0 else None,
                 side_wall_y_m=cfg.side_wall_y_m if cfg.side_wall else None,
                 points_per_segment=cfg.stokeslet_points_per_segment,
                 head_points=12 * cfg.stokeslet_points_per_segment, mu=mu,
                 flow_m_s=[float(v) for v in cfg.flow_m_s],
                 head_force_n=[float(v) for v in cfg.head_force_n])


def make_camera(cfg: SwimmerConfig) -> Camera | None:
    if cfg.camera_rate_hz > 0:
        return Camera(cfg.camera_rate_hz, cfg.camera_latency_s, cfg.camera_noise_m)
    return None


def gradient_of(cfg: SwimmerConfig) -> np.ndarray:
    a, s = cfg.gradient_axial_t_per_m, cfg.gradient_shear_t_per_m
    return np.array([[a, s], [s, -a]])


class Swimmers:
    """The node's swimmers, one input, advanced together.

    ``sim`` is the main sim (the node's own swimmer, or the whole coupled
    group); ``members`` the further swimmers.  Outputs come as (name,
    output) pairs, name "" for the node's own."""

    def __init__(self, cfg: SwimmerConfig, notes=None):
        self.params = cfg.design_params()
        self.body_model = build_model(cfg, self.params)
        entries = cfg.entries()
        self.coupled = bool(entries) and getattr(self.body_model, "dense", False)
        self.model = self.body_model
        group = []
        if self.coupled:
            from ..model.hydro import StokesletGroup
            group = [build_model(cfg, ep, mu=self.body_model.mu) for _, ep, _, _ in entries]
            self.model = StokesletGroup([self.body_model] + group)
        self.gradient = gradient_of(cfg)
        self.method = cfg.integrator
        self.members = [Member(name, p, pose, group[k] if self.coupled else build_model(cfg, p),
                               k + 1, entry)
                        for k, (name, p, pose, entry) in enumerate(entries)]
        self.sim = SwimmerSim(self.model, self.initial_state(cfg), rtol=cfg.rtol,
                              method=self.method, publish_period_ns=cfg.publish_period_ns,
                              marker_period_ns=cfg.marker_period_ns, camera=make_camera(cfg),
                              gradient_t_per_m=self.gradient)
        if not self.coupled:
            for m in self.members:
                m.sim = SwimmerSim(m.model, m.initial_state(), rtol=cfg.rtol, method=self.method,
                                   publish_period_ns=cfg.publish_period_ns,
                                   marker_period_ns=cfg.marker_period_ns,
                                   gradient_t_per_m=self.gradient)

    # ------------------------------------------------------------ set-up
    def initial_state(self, cfg: SwimmerConfig) -> np.ndarray:
        y = self.body_model.straight_state(cfg.initial_x_m, cfg.initial_y_m,
                                           cfg.initial_theta_rad)
        if self.coupled:
            y = np.concatenate([y] + [m.model.straight_state(*m.pose) for m in self.members])
        return y

    def own(self) -> list:
        """The members with sims of their own (not a coupled group's)."""
        return [m for m in self.members if m.sim is not None]

    def design(self, cfg: SwimmerConfig) -> Design:
        """What the rig needs to know about the node's own swimmer."""
        source = f"params_file {cfg.params_file}" if cfg.params_file else f"preset {cfg.preset}"
        return _design(self.params, self.body_model, source)

    def member_design(self, m: Member) -> Design:
        d = _design(m.params, m.model, f"swimmers entry {m.entry}")
        if self.coupled:
            d = Design(**{**d.__dict__, "hydro": describe(self.model)})
        return d

    def reconfigure(self, cfg: SwimmerConfig, changed) -> None:
        """Run-time settings: output periods, tolerance, camera."""
        for s in [self.sim] + [m.sim for m in self.own()]:
            s.publish_period_ns, s.marker_period_ns = cfg.publish_period_ns, cfg.marker_period_ns
            if "rtol" in changed:
                s.set_rtol(cfg.rtol)
        if any(k.startswith("camera_") for k in changed):
            if self.sim.dims == 3:
                return                       # (the rig says so: no camera in space)
            self.sim.set_camera(make_camera(cfg))

    # ------------------------------------------------------------ input
    def command(self, t_ns: int, B, min_gap_ns: int) -> tuple[int, bool]:
        used, merged = self.sim.command(t_ns, B, min_gap_ns)
        for m in self.own():
            m.sim.command(used, B, min_gap_ns)        # the same input, same instant
        return used, merged

    def samples(self, t, B, dB) -> None:
        self.sim.samples(t, B, dB)
        for m in self.own():
            m.sim.samples(t, B, dB)

    # ------------------------------------------------------------ time
    def start(self) -> list:
        """Every swimmer's state at the start (forced out)."""
        out = [(m.name, o) for m in self.own() for o in m.sim.outputs(force=True)]
        return out + self._tag(self.sim.outputs(force=True))

    def reset_main(self, y0) -> list:
        """The main sim alone back to its start (after its solver failed)."""
        return self._tag(self.sim.reset(y0))

    def reset(self, y0) -> list:
        out = self._tag(self.sim.reset(y0))
        for m in self.own():
            out += [(m.name, o) for o in m.sim.reset(m.initial_state())]
        return out

    def advance(self, limit_ns: int, on_member_failure, **kw) -> list:
        """The main sim towards ``limit_ns`` (SwimmerSim.advance's keywords),
        then the others to the same instant (a loop then sees every
        swimmer's state before the frame goes out).  A member whose solver
        fails is reset (``on_member_failure(name, exc)``)."""
        out = self._tag(self.sim.advance(limit_ns, **kw))
        out += self.advance_members(on_member_failure)
        return out

    def advance_members(self, on_member_failure) -> list:
        from ..model import SolverError
        out = []
        for m in self.own():
            if m.sim.t_ns >= self.sim.t_ns:
                continue
            try:
                got = m.sim.advance(self.sim.t_ns)
            except (SolverError, ValueError, np.linalg.LinAlgError) as exc:
                on_member_failure(m.name, exc)
                got = m.sim.reset(m.initial_state())
            out += [(m.name, o) for o in got]
        return out

    def _tag(self, outs) -> list:
        """The main sim's outputs as (name, output): a coupled group's state
        is split into every member's (their parts of the group's state)."""
        tagged = []
        for o in outs:
            tagged.append(("", o))
            if self.coupled and isinstance(o, (State, Markers)):
                tagged += self._members_at(o)
        return tagged

    def _members_at(self, o) -> list:
        ys = self.model.split(o.y)
        out = []
        if isinstance(o, State):
            dys = self.model.split(o.dy)
        for m in self.members:
            if isinstance(o, State):
                st, an, head, yaw, vc, w = body_state(m.model, ys[m.index], dys[m.index])
                out.append((m.name, State(o.t_ns, st, an, head, yaw, vc, w, True)))
            else:
                out.append((m.name, Markers(o.t_ns, m.model.segment_starts(ys[m.index]),
                                            m.model.segment_angles(ys[m.index]))))
        return out


def _design(p, model, source: str) -> Design:
    return Design(name=p.name, source=source, n_segments=int(p.n_segments),
                  total_length_m=float(p.total_length), head_length_m=float(p.lengths[0]),
                  pivot_offset_m=float(pivot_offset(p)), hydro=describe(model),
                  params=p.to_dict())
