"""The swimmer's configuration (no rclpy): every parameter of the swimmer
node, with its default, range and meaning -- the one definition the node
declares, ``--help`` prints, the offline loop runs with and
docs/interfaces.md lists (:mod:`mml_msgs_py.config`)."""

from __future__ import annotations

import math

from dataclasses import dataclass

from mml_msgs_py import names
from mml_msgs_py.clock import period_ns, seconds_to_ns
from mml_msgs_py.config import param, specs_of

from ..model import load_params, preset
from ..model.medium import HYDRO
from ..model.params import PRESETS, design_spec

CLOCK_MODES = ("wall", "lockstep")


def _check_params_file(v: str):
    if v == "":
        return None
    try:
        load_params(v)
    except ValueError as exc:
        return str(exc)
    return None


def parse_swimmer(entry: str):
    """'NAME=DESIGN[@x,y[,theta]]' -> (name, SwimmerParams, (x, y, theta)):
    DESIGN a preset or a JSON file, x and y in um, theta in rad
    (:func:`mml_sim.model.params.design_spec`)."""
    name, eq, rest = entry.partition("=")
    if not eq or not names.is_token(name):
        raise ValueError(f"{entry!r}: expected NAME=DESIGN[@x,y[,theta]], NAME a ROS name "
                         "token (letters, digits, _)")
    try:
        p, pose = design_spec(rest)
    except ValueError as exc:
        raise ValueError(f"{entry!r}: {exc}") from None
    pose = pose or (0.0, 0.0)
    return name, p, pose + (0.0,) * (3 - len(pose))


def _check_vector(limit: float, unit: str):
    def check(v) -> str | None:
        try:
            x = [float(c) for c in v]
        except (TypeError, ValueError):
            return f"expected [x, y] in {unit}"
        if len(x) != 2 or any(isinstance(c, (bool, str)) for c in v):
            return f"expected [x, y] in {unit}, got {list(v)!r}"
        if not all(math.isfinite(c) and abs(c) <= limit for c in x):
            return f"each component finite and within +-{limit:g} {unit}"
        return None
    return check


def _check_swimmers(v) -> str | None:
    seen = set()
    for e in v:
        if e == "":
            continue
        try:
            name = parse_swimmer(e)[0]
        except ValueError as exc:
            return str(exc)
        if name in seen:
            return f"swimmer name {name!r} given twice"
        seen.add(name)
    return None


@dataclass(frozen=True)
class SwimmerConfig:
    # ---- structural (read-only after start)
    preset: str = param("table1", "swimmer design: a preset of the paper", read_only=True,
                        choices=tuple(PRESETS))
    n_tail: int = param(10, "tail segments of a chain preset (same total length)", 1, 400,
                        read_only=True)
    params_file: str = param("", "JSON swimmer file (SwimmerParams.to_dict); overrides preset",
                             read_only=True, check=_check_params_file)
    clock_mode: str = param("wall", "wall: simulated time follows the wall clock at "
                            "real_time_factor; lockstep: it advances only as far as the stamped "
                            "field samples reach (deterministic loops)", read_only=True,
                            choices=CLOCK_MODES)
    dims: int = param(2, "2: the paper's planar swimmer (a field's z is counted and ignored); "
                      "3: the swimmer in space (model.chain3d: the field's z used, full 3D "
                      "odometry and segment poses; hydro rft only, no gradient, flow, head "
                      "force, camera or further swimmers)", 2, 3, read_only=True)
    integrator: str = param("radau", "radau (Radau IIA, order 9) or ros34pw2 (Rosenbrock-W, "
                            "order 3)", read_only=True, choices=("radau", "ros34pw2"))
    hydro: str = param("rft", "hydrodynamics: rft (free space, the paper), wall (near-wall RFT: "
                       "wall_height_m and/or side_wall) or stokeslet (hydrodynamic "
                       "interactions; dense and ~100x slower than real time: lockstep)",
                       read_only=True, choices=HYDRO)
    wall_height_m: float = param(0.0, "hydro wall: a plane wall parallel to the swimming plane "
                                 "this far below the swimmer's axis (m); 0 = none", 0.0, 1.0,
                                 read_only=True)
    side_wall: bool = param(False, "hydro wall: a wall perpendicular to the plane, the line y = "
                            "side_wall_y_m (the drag depends on the distance to it)",
                            read_only=True)
    side_wall_y_m: float = param(-50e-6, "where the side wall is (m); the fluid is above it",
                                 -1.0, 1.0, read_only=True)
    stokeslet_points_per_segment: int = param(4, "hydro stokeslet: points per tail segment (the "
                                              "head sphere gets 12 times as many); 4 is fast and "
                                              "up to 18 % off the converged drift, 8 within 5 % "
                                              "(the report's convergence study)", 1, 64,
                                              read_only=True)
    gradient_axial_t_per_m: float = param(0.0, "a field gradient about the origin: dBx/dx = "
                                          "-dBy/dy (T/m); each magnetic segment feels B where it "
                                          "is and the force grad(m.B) (either integrator; "
                                          "not with hydro stokeslet)", -1e3, 1e3,
                                          read_only=True)
    gradient_shear_t_per_m: float = param(0.0, "the gradient's dBx/dy = dBy/dx (T/m)", -1e3,
                                          1e3, read_only=True)
    swimmers: list = param([""], "more swimmers under the same field, each "
                           "NAME=DESIGN[@x,y[,theta]] (DESIGN a preset or JSON file, x and y in "
                           "um): topics NAME/mml/segments, NAME/mml/head/odom, NAME/mml/markers, "
                           "NAME/mml/swimmer/design (independent under rft and wall; with hydro "
                           "stokeslet all swim in one flow, coupled)", read_only=True,
                           check=_check_swimmers)
    flow_m_s: list = param([0.0, 0.0], "a uniform background flow [vx, vy] past the swimmers "
                           "(m/s; hydro rft or wall): a disturbance for the controller",
                           read_only=True, check=_check_vector(1e-3, "m/s"))
    head_force_n: list = param([0.0, 0.0], "a constant force [Fx, Fy] on each head's centre "
                               "(N; hydro rft or wall), e.g. an optical trap's pull",
                               read_only=True, check=_check_vector(1e-9, "N"))
    start_paused: bool = param(False, "start with the physics paused (resume: /mml/pause "
                               "false), e.g. until the other nodes and a recorder have "
                               "subscribed", read_only=True)
    # ---- run time
    initial_x_m: float = param(0.0, "head free end x at start and after reset (m)", -1.0, 1.0)
    initial_y_m: float = param(0.0, "head free end y at start and after reset (m)", -1.0, 1.0)
    initial_theta_rad: float = param(0.0, "initial direction of the straight swimmer (rad)",
                                     -10.0, 10.0)
    real_time_factor: float = param(1.0, "simulated seconds per wall second (wall mode); the "
                                    "most allowed (lockstep)", 0.01, 1000.0)
    max_advance_s: float = param(0.25, "most simulated time the clock may run ahead of what was "
                                 "integrated before it is re-anchored (falling behind) (s)",
                                 1e-3, 10.0)
    tick_hz: float = param(500.0, "wall-clock rate of the simulation timer (Hz)", 10.0, 5000.0)
    publish_rate_hz: float = param(100.0, "state output rate in simulated time (Hz)", 0.1,
                                   2000.0)
    marker_rate_hz: float = param(20.0, "marker output rate in simulated time (Hz)", 0.0, 200.0)
    b_max_t: float = param(0.05, "coil workspace field limit |B| (T); larger commands are "
                           "clamped", 0.0, 10.0)
    field_timeout_s: float = param(1.0, "watchdog: wall mode, the field is set to zero after "
                                   "this long without a command or sample batch; lockstep, a "
                                   "generator silent this long is reported gone (wall s)",
                                   0.01, 3600.0)
    command_time: str = param("received", "wall mode: a field command acts from when the "
                              "middleware received it (received) or when its publisher sent it "
                              "(sent: the sender's spacing, unbunched by delivery; a late one "
                              "acts at once)", choices=("received", "sent"))
    min_hold_s: float = param(1e-4, "commands closer than this in simulated time merge (the "
                              "later replaces the earlier; counted as merged) (s)", 0.0, 1.0)
    rtol: float = param(1e-4, "integrator tolerance (relative to body length / 1 rad); 1e-4 "
                        "keeps the drift per cycle within ~1e-4 of the offline core", 1e-7, 1e-2)
    run_until_s: float = param(-1.0, "pause when simulated time reaches this (s); -1 = never",
                               -1.0, 1e9)
    step_s: float = param(0.01, "simulated time one /mml/step call advances (s)", 1e-6, 1e4)
    camera_rate_hz: float = param(0.0, "tracking camera frame rate (Hz, simulated); 0 = ground "
                                  "truth", 0.0, 1000.0)
    camera_latency_s: float = param(0.0, "camera latency (s)", 0.0, 10.0)
    camera_noise_m: float = param(0.0, "camera position noise, std dev per axis (m)", 0.0, 1e-3)
    publish_clock: bool = param(True, "publish /clock (this node owns simulated time).  /clock "
                                "is global: of several swimmers that publish it, the one whose "
                                "full name sorts first keeps it (of two of the same name, the "
                                "older), the others stop (WARN)")

    # ---- derived (the one place they are computed)
    @property
    def lockstep(self) -> bool:
        return self.clock_mode == "lockstep"

    @property
    def publish_period_ns(self) -> int:
        return period_ns(self.publish_rate_hz)

    @property
    def marker_period_ns(self) -> int:
        return period_ns(self.marker_rate_hz)

    @property
    def max_advance_ns(self) -> int:
        return seconds_to_ns(self.max_advance_s)

    @property
    def min_hold_ns(self) -> int:
        return seconds_to_ns(self.min_hold_s)

    @property
    def run_until_ns(self) -> int | None:
        return seconds_to_ns(self.run_until_s) if self.run_until_s >= 0 else None

    @property
    def step_ns(self) -> int:
        return max(1, seconds_to_ns(self.step_s))

    def design_params(self):
        """The node's own swimmer (SwimmerParams) from the preset or the file."""
        if self.params_file:
            return load_params(self.params_file)
        kw = {"n_tail": self.n_tail} if self.preset != "two_link" else {}
        return preset(self.preset, **kw)

    def entries(self) -> list:
        """The further swimmers: (name, params, pose, entry text)."""
        return [parse_swimmer(e) + (e,) for e in self.swimmers if e]


SPECS = specs_of(SwimmerConfig)
