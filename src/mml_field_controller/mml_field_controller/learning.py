"""A learning environment over the rig's own core (Gymnasium), with the
controller node's observation and action semantics (no rclpy).

* observation (what the tracker gives, as the controller sees it): the
  current waypoint and the one after it relative to the head, in um, and the
  head's direction (cos, sin) -- :func:`observe`, the one definition the
  controller node uses too for ``law:=python:module.function``
  (:mod:`.policy`);
* action: the field's mean axis, rad (the controller's heading);
* step: one odometry message (``feedback_rate_hz``, or a camera's frames
  with its latency and noise) -- the lockstep loop of
  :mod:`.loop`, so the swimmer, generator and timing are the nodes';
* reward: progress of the cycle-averaged head along the path (um) minus
  ``cross_track_weight`` x its distance to the path (um) x step time (s);
* terminated when every waypoint is reached in order (the controller's
  arrival rule), truncated at ``max_time_s``.

Deterministic under a seed (the camera noise is drawn from the env's
generator); ``make_vector_env`` gives synchronous vectorised copies.
Registered as ``mml/SwimmerTrack-v0``:
``gymnasium.make("mml_field_controller.learning:mml/SwimmerTrack-v0")``
imports this module and makes one (or ``import mml_field_controller.learning``
first, then ``gymnasium.make("mml/SwimmerTrack-v0")``).  ``render_mode``
"rgb_array": ``render()`` draws the path, the head's track and the swimmer.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from mml_sim.model import ChainModel, preset
from mml_sim.model.tracking import Camera

from .config import GeneratorConfig
from .guidance import Guidance, GuidanceSettings
from .loop import LockstepLoop, rig_configs
from .paths import Polyline
from .policy import observe

SQUARE = np.array([[105, 0], [105, 100], [5, 100], [5, 0]], dtype=float) * 1e-6


class SwimmerTrackEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, waypoints=SQUARE, swimmer: str = "table1", start_um=(-20.0, 0.0),
                 feedback_rate_hz: float = 25.0, camera: tuple | None = None,
                 max_time_s: float = 120.0, cross_track_weight: float = 0.1,
                 generator: GeneratorConfig | None = None, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode: {render_mode!r} is not one of "
                             f"{self.metadata['render_modes']} (or None)")
        self.render_mode = render_mode
        self._track: list = []
        self.waypoints = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        self.model = ChainModel(preset(swimmer))
        self.start = (float(start_um[0]) * 1e-6, float(start_um[1]) * 1e-6)
        sw, gen = rig_configs(feedback_rate_hz=feedback_rate_hz)
        self.swimmer_cfg, self.generator_cfg = sw, generator or gen
        self.camera_spec = camera            # (rate_hz, latency_s, noise_m) or None
        self.max_time_s = float(max_time_s)
        self.w_ct = float(cross_track_weight)
        self.observation_space = gym.spaces.Box(-1e4, 1e4, shape=(6,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-math.pi, math.pi, shape=(1,), dtype=np.float32)
        self._loop = None

    def _observe(self) -> np.ndarray:
        _, xy, yaw = self._last
        return observe(xy, yaw, self.waypoints, self._g.index)

    # ------------------------------------------------------------- API
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        cam = None
        if self.camera_spec is not None:
            rate, latency, noise = self.camera_spec
            cam = Camera(rate, latency, noise, seed=int(self.np_random.integers(2**31)))
        y0 = self.model.straight_state(self.start[0], self.start[1], 0.0)
        self._loop = LockstepLoop(self.model, self.swimmer_cfg, self.generator_cfg, camera=cam,
                                  y0=y0)
        self._g = Guidance(GuidanceSettings.for_rig(self.model.params,
                                                    self.generator_cfg.frequency_hz))
        self._g.set_waypoints(self.waypoints)
        self._last = self._loop.next_odometry()
        self._g.update(self._last[0] * 1e-9, self._last[1], self._last[2])
        self._poly = None
        self._progress = 0.0
        self._track = [self._last[1]]
        return self._observe(), self._info()

    def _info(self) -> dict:
        """What reset and step report: simulated time, the waypoint being
        sought, how many were reached."""
        return {"t_s": self._last[0] * 1e-9, "waypoint_index": self._g.index,
                "reached": len(self._g.reached)}

    def _along(self, p) -> tuple[float, float]:
        """(arc length of p's projection on the current leg, counted from the
        path's start; its distance to the path).  The leg is the one towards
        the current waypoint, so a path that comes back near its start never
        counts as done early."""
        k = min(self._g.index, len(self._poly.L) - 1)
        x = np.asarray(p, dtype=float).reshape(1, 2)
        _, s = self._poly.project(x, k, k + 1)
        d, _ = self._poly.project(x)
        return float(s[0]), float(d[0])

    def step(self, action):
        if self._loop is None:
            raise RuntimeError("step before reset: call reset() first")
        a = np.asarray(action, dtype=float)
        if a.size != 1 or a.ndim > 1:
            raise ValueError(f"action: one heading (shape (1,) or a number), got shape "
                             f"{a.shape}")
        theta = float(a.reshape(-1)[0])
        if not math.isfinite(theta):
            raise ValueError(f"action: the heading must be finite, got {theta!r}")
        stamp, _, _ = self._last
        self._loop.answer(stamp, theta)
        prev_t = self._last[0]
        self._last = self._loop.next_odometry()
        t_ns, xy, yaw = self._last
        self._g.update(t_ns * 1e-9, xy, yaw)
        avg = self._g.averaged()
        reward = 0.0
        if avg is not None:
            if self._poly is None:
                self._poly = Polyline(np.vstack([avg, self.waypoints]))
            s, d = self._along(avg)
            reward = (s - self._progress) * 1e6 - self.w_ct * d * 1e6 * (t_ns - prev_t) * 1e-9
            self._progress = max(self._progress, s)
        terminated = bool(self._g.done)
        truncated = t_ns * 1e-9 >= self.max_time_s
        self._track.append(xy)
        return (self._observe(), float(reward), terminated, bool(truncated and not terminated),
                self._info())

    def render(self):
        """rgb_array: the waypoints and the path through them, the head's
        track so far and the swimmer now (an (H, W, 3) uint8 image); None
        without a render mode."""
        if self.render_mode != "rgb_array" or self._loop is None:
            return None
        import matplotlib
        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        fig = Figure(figsize=(4, 4), dpi=80)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        um = 1e6
        tr = np.asarray(self._track) * um
        wp = self.waypoints * um
        ax.plot(np.r_[tr[0, 0], wp[:, 0]], np.r_[tr[0, 1], wp[:, 1]], "--", color="0.6")
        ax.plot(wp[:, 0], wp[:, 1], "o", color="tab:orange")
        ax.plot(tr[:, 0], tr[:, 1], color="tab:blue", lw=0.8)
        _, xy, yaw = self._last
        body = self.model.params.total_length * um
        ax.plot([xy[0] * um, xy[0] * um + body * math.cos(yaw)],
                [xy[1] * um, xy[1] * um + body * math.sin(yaw)], color="k", lw=2)
        ax.set_aspect("equal")
        ax.set_title(f"t = {self._last[0] * 1e-9:.1f} s, waypoint {self._g.index + 1}"
                     f"/{len(self.waypoints)}", fontsize=9)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def make_vector_env(n: int, **kwargs) -> gym.vector.SyncVectorEnv:
    """``n`` copies in one synchronous vector environment."""
    return gym.vector.SyncVectorEnv([lambda: SwimmerTrackEnv(**kwargs) for _ in range(n)])


if "mml/SwimmerTrack-v0" not in gym.registry:
    gym.register(id="mml/SwimmerTrack-v0",
                 entry_point="mml_field_controller.learning:SwimmerTrackEnv")
