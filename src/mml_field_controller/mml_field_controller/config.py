"""The field generator's and the controller's configurations (no rclpy): the
one definition of each node's parameters -- what the node declares,
``--help`` prints, the offline loop runs with and docs/interfaces.md
lists (:mod:`mml_msgs_py.config`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from mml_msgs_py.clock import period_ns, seconds_to_ns
from mml_msgs_py.config import param, specs_of

from .coil import MODES
from .coilset import PRESETS as COIL_PRESETS, load_coilset
from .guidance import LAWS, GuidanceSettings
from .policy import check_law


def _check_coil_model(v) -> str | None:
    if v == "ideal":
        return None
    try:
        load_coilset(v)
    except ValueError as exc:
        return str(exc)
    return None


def _check_axis(v) -> str | None:
    try:
        x = [float(c) for c in v]
    except (TypeError, ValueError):
        return "expected [x, y, z]"
    if len(x) != 3 or any(isinstance(c, (bool, str)) for c in v):
        return f"expected [x, y, z], got {list(v)!r}"
    if not all(math.isfinite(c) for c in x) or not any(x):
        return "finite components, not all zero"
    return None


@dataclass(frozen=True)
class GeneratorConfig:
    mode: str = param("oscillating", "off | constant | oscillating (eq. 11) | rotating "
                      "(eqs. 13-14) | turn (eqs. 13, 15) | steer (axis from the controller) | "
                      "conical (a field in space, for the swimmer's dims 3: b_par_t along "
                      "conical_axis, b_perp_t turning about it at frequency_hz)", choices=MODES)
    clock_mode: str = param("wall", "wall: mml/field at output_rate_hz of wall time, the "
                            "waveform at ROS time; lockstep: stamped samples answering the "
                            "swimmer's frames", read_only=True, choices=("wall", "lockstep"))
    b_par_t: float = param(0.01, "field along the mean axis: Bx of eq. 11, B_par of eq. 13 (T)",
                           -1.0, 1.0)
    b_perp_t: float = param(0.01, "oscillating transverse amplitude: By / B_perp (T)", -1.0, 1.0)
    frequency_hz: float = param(8.0, "oscillation frequency (Hz); the phase stays continuous "
                                "when it changes", 0.01, 1000.0)
    t_max_s: float = param(40.0, "slow period T_max of eqs. 14-15 (s)", 0.01, 1e6)
    heading_rad: float = param(0.0, "mean axis of the constant / oscillating modes (rad)",
                               -10.0, 10.0)
    dims: int = param(2, "3: the field in space, for the swimmer's dims 3 -- every mode's "
                      "samples and commands carry bz (0 in the planar modes), and steer mode "
                      "takes the stamped axis' elevation as well (its z)", 2, 3, read_only=True)
    conical_axis: list = param([1.0, 0.0, 0.0], "the conical mode's axis [x, y, z] (any "
                               "length but zero)", check=_check_axis)
    output_rate_hz: float = param(500.0, "wall mode: output rate (Hz of wall time, a steady "
                                  "timer whatever use_sim_time says)", 1.0, 10000.0)
    sample_rate_hz: float = param(100.0, "lockstep: sample rate in simulated time (Hz); the "
                                  "swimmer interpolates cubic Hermite (100 Hz: drift within 2e-4 "
                                  "of the continuous field at 8 Hz)", 1.0, 100000.0,
                                  read_only=True)
    lead_s: float = param(0.16, "lockstep: samples are sent this far ahead of the swimmer's "
                          "clock (s); in steer mode, the loop's control latency", 1e-5, 100.0,
                          read_only=True)
    batch_s: float = param(0.04, "lockstep: one message per this much simulated time (s), a "
                           "whole number of sample periods; each batch end is a swimmer frame",
                           1e-5, 100.0, read_only=True)
    ack_timeout_s: float = param(10.0, "lockstep steer: a frame whose answer (the controller's "
                                 "stamped heading) has not come this long, while the controller "
                                 "is alive, is served with the field off (ERROR; never with a "
                                 "stale heading).  Longer than a DDS repair of a message dropped "
                                 "under load (wall s)", 0.01, 3600.0)
    b_max_t: float = param(0.05, "coil limit on |B| (T)", 0.0, 10.0)
    slew_rate_t_per_s: float = param(100.0, "coil slew-rate limit on |dB/dt| (T/s)", 1e-6, 1e9)
    heading_timeout_s: float = param(1.0, "steer mode: field off when neither a heading nor "
                                     "the controller's status (its heartbeat) has come for this "
                                     "long (wall s)", 0.01, 3600.0)
    stop_ramp_s: float = param(2.0, "steer mode: when the controller turns the field off "
                               "(done, or no feedback) it fades to zero over this long, so the "
                               "swimmer rests at its mean position; 0 = at once.  The "
                               "generator's own timeouts always cut it at once (s)", 0.0, 60.0,
                               read_only=True)
    coil_model: str = param("ideal", "ideal (the waveform is the field, clamped by b_max_t and "
                            "the slew rate) | helmholtz | emns8 | the path of a coil-set JSON "
                            "file: the field the coils' actual currents make (presets "
                            f"{sorted(COIL_PRESETS)})", read_only=True, check=_check_coil_model)
    clock_timeout_s: float = param(1.0, "field off when the swimmer's status (its heartbeat) "
                                   "has not come for this long, or with use_sim_time ROS time "
                                   "has not advanced while the swimmer is not paused (wall s)",
                                   0.01, 3600.0)

    @property
    def lockstep(self) -> bool:
        return self.clock_mode == "lockstep"

    @property
    def sample_period_ns(self) -> int:
        return period_ns(self.sample_rate_hz)

    @property
    def lead_ns(self) -> int:
        return seconds_to_ns(self.lead_s)

    @property
    def batch_ns(self) -> int:
        return seconds_to_ns(self.batch_s)


def _minus_one_or(lo: float, what: str):
    return lambda v: None if v == -1.0 or v >= lo else f"must be -1 ({what}) or >= {lo:g}"


@dataclass(frozen=True)
class ControllerConfig:
    waypoints: list = param([0.0], "flat list x0, y0, x1, y1, ... (m, world frame; with dims 3 "
                            "x0, y0, z0, x1, ...); [0.0] or an empty list = none (stops: field "
                            "off, state idle)", dynamic=True)
    dims: int = param(2, "3: steering in space, with the swimmer and the generator in dims 3 -- "
                      "waypoints and mml/waypoints poses with z, the planar law on x-y and the "
                      "elevation law (mml_field_controller.elevation) on the height, sent as "
                      "the stamped axis' z", 2, 3, read_only=True)
    max_waypoints: int = param(1000, "the most waypoints a path may have (a longer one is "
                               "refused)", 1, 100000)
    workspace_radius_m: float = param(5e-3, "coil workspace: waypoints farther than this from "
                                      "the world origin are refused (m)", 1e-6, 1.0)
    tolerance_m: float = param(5e-6, "arrival tolerance on the cycle-averaged head position "
                               "(m)", 1e-9, 1e-2)
    law: str = param("corner", "guidance law: corner (the pivot follows a path made so that the "
                     "head, dragged behind it, passes every waypoint: arcs tangent to both legs "
                     "at the pivot offset, or, with legs shorter than twice the offset, the "
                     "pivot that drags the head along the polyline itself), lookahead (line of sight per leg: the "
                     "head swings out at corners), mpc (model-predictive: chooses the heading "
                     "over a receding horizon by simulating the announced swimmer in the "
                     "announced field, mml_field_controller.mpc), or python:module.function -- "
                     "any callable f(observation[, info]) -> action in [-1, 1] (the field's axis "
                     "turned by action x 90 deg from the averaged body), with the learning "
                     "environment's observation and action (mml_field_controller.policy.LawView)",
                     read_only=True, check=lambda v: check_law(v, LAWS))
    lookahead_m: float = param(10e-6, "pursuit distance along the path (corner) or the leg "
                               "(lookahead) (m)", 1e-9, 1e-2)
    turn_rate_rad_s: float = param(0.5, "limit on the commanded heading's turn rate (rad/s)",
                                   1e-3, 100.0)
    average_s: float = param(-1.0, "window of the cycle average (s); -1 = one period of the "
                             "generator's frequency (mml/field/waveform)", -1.0, 100.0,
                             check=_minus_one_or(1e-3, "from the generator"))
    pivot_offset_m: float = param(-1.0, "head centre -> swimmer's centre of rotation along the "
                                  "body (m); -1 = from the swimmer's design "
                                  "(mml/swimmer/design)", -1.0, 1e-2,
                                  check=_minus_one_or(0.0, "from the swimmer"))
    mpc_horizon_m: float = param(50e-6, "law mpc: each plan looks as far ahead as the swimmer "
                                 "swims this far at its straight speed (m), ...", 1e-6, 1e-2)
    mpc_horizon_s: float = param(8.0, "law mpc: ... but at most this long, after the latency "
                                 "(s)", 0.25, 30.0)
    mpc_step_s: float = param(1.0, "law mpc: time between decisions (s)", 0.05, 10.0)
    latency_s: float = param(-1.0, "law mpc: command -> field delay (s); -1 = the generator's "
                             "lead_s (mml/field/waveform)", -1.0, 10.0,
                             check=_minus_one_or(0.0, "from the generator"))
    waypoint_timeout_s: float = param(120.0, "skip a waypoint not reached in this time (s)",
                                      0.1, 1e6)
    integral_gain: float = param(GuidanceSettings.integral_gain, "law corner: heading (rad) per "
                                 "(m s) of the head's cross-track error integrated as a "
                                 "world-frame vector (the error along each leg's normal), which "
                                 "rejects a background flow; 0 = none", 0.0, 1e6)
    hold_station: bool = param(True, "after the last waypoint, hold station there: the field "
                               "off while the head rests near it, on again to come back when it "
                               "drifts out of tolerance_m and keeps going; in a flow (the drift "
                               "measured while the field is off) facing upstream, in pulses of "
                               "the field whenever the head is 0.6 x tolerance_m downstream "
                               "(false: the field stays off)")
    max_reapproaches: int = param(2, "a missed waypoint (the head came close, then receded by "
                                  "a tolerance) is approached again this often, then skipped",
                                  0, 100)
    feedback_timeout_s: float = param(1.0, "field off (NaN heading) when the swimmer's status "
                                      "has not come for this long, or in wall mode no odometry "
                                      "for this long of ROS or wall time (not while the swimmer "
                                      "is paused)", 0.01, 3600.0)
    rate_hz: float = param(20.0, "rate of the watchdog / diagnostics check (Hz)", 0.1, 1000.0)


GENERATOR_SPECS = specs_of(GeneratorConfig)
CONTROLLER_SPECS = specs_of(ControllerConfig)
