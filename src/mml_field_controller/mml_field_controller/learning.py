"""A learning environment over the rig's own core (Gymnasium), with the
controller node's observation and action semantics (no rclpy).

* observation and action: :class:`.policy.LawView`, the one definition the
  controller node uses too for ``law:=python:module.function``: the path
  ahead in the swimmer's stroke-averaged frame, scaled and bounded; the
  action one number in [-1, 1] that turns the field's axis from the
  averaged body (checked: NaN, out of range or not one number is a
  ValueError and changes nothing);
* step: one odometry message (``feedback_rate_hz``, or a camera's frames
  with its latency and noise) -- the lockstep loop of :mod:`.loop`, so the
  swimmer, generator and timing are the nodes';
* reward (um): progress of the cycle-averaged head along the path since
  the last step (signed: going back costs what going on earned), minus
  ``cross_track_weight`` x its distance from the path (um) x step time (s),
  plus ``waypoint_bonus`` for each waypoint reached, minus
  ``skip_penalty`` for each one given up (missed and not reached on the
  re-approaches), minus ``leave_penalty`` on leaving the corridor;
* terminated when every waypoint is done (the controller's arrival rule,
  its misses and skips) or when the averaged head is more than
  ``corridor_um`` from the path; truncated at ``max_time_s``;
* ``waypoints="random"`` / ``start="random"``: a new path (2-4 legs of
  60-150 um, turns of 30-135 deg either way) or start pose (+-10 um,
  +-45 deg) at every reset, drawn from the env's seeded generator;
* info (reset and step alike): simulated time, waypoint index, reached and
  skipped counts, the cross-track distance and ``expert_action``, the
  corner law's answer in this action space (for imitation, or as a
  baseline: its return is positive, tests/test_learning.py).

Deterministic under a seed; ``make_vector_env(n, asynchronous=True)``
runs the copies in processes.  Registered as ``mml/SwimmerTrack-v0``:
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
from .paths import Polyline, turtle
from .policy import OBS_CLIP, OBS_SIZE, LawView

SQUARE = np.array([[105, 0], [105, 100], [5, 100], [5, 0]], dtype=float) * 1e-6
START_UM = (-20.0, 0.0)


def random_path(rng: np.random.Generator, start_um=START_UM) -> np.ndarray:
    """2-4 legs of 60-150 um with turns of 30-135 deg either way, the first
    leg along +x from 20 um ahead of ``start_um`` (m, (K, 2))."""
    n = int(rng.integers(2, 5))
    legs = rng.uniform(60.0, 150.0, n)
    turns = rng.uniform(30.0, 135.0, n - 1) * rng.choice([-1.0, 1.0], n - 1)
    pts = turtle(legs, turns)                      # m, from (0, 0) heading +x
    return pts + np.array([start_um[0] + 20.0, start_um[1]]) * 1e-6


class SwimmerTrackEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, waypoints=SQUARE, swimmer: str = "table1", start="fixed",
                 start_um=START_UM, feedback_rate_hz: float = 25.0,
                 camera: tuple | None = None, max_time_s: float = 120.0,
                 cross_track_weight: float = 0.1, waypoint_bonus: float = 10.0,
                 corridor_um: float = 60.0, leave_penalty: float = 100.0,
                 skip_penalty: float = 50.0, generator: GeneratorConfig | None = None, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode: {render_mode!r} is not one of "
                             f"{self.metadata['render_modes']} (or None)")
        if start not in ("fixed", "random"):
            raise ValueError(f"start: 'fixed' or 'random', got {start!r}")
        self.render_mode = render_mode
        self._track: list = []
        self.random_path = isinstance(waypoints, str)
        if self.random_path and waypoints != "random":
            raise ValueError(f"waypoints: an array of (x, y) (m) or 'random', got {waypoints!r}")
        self.waypoints = (np.zeros((0, 2)) if self.random_path
                          else np.asarray(waypoints, dtype=float).reshape(-1, 2))
        self.model = ChainModel(preset(swimmer))
        self.start, self.start_um = start, (float(start_um[0]), float(start_um[1]))
        sw, gen = rig_configs(feedback_rate_hz=feedback_rate_hz)
        self.swimmer_cfg, self.generator_cfg = sw, generator or gen
        self.camera_spec = camera            # (rate_hz, latency_s, noise_m) or None
        self.max_time_s = float(max_time_s)
        self.w_ct = float(cross_track_weight)
        self.bonus, self.corridor_m = float(waypoint_bonus), float(corridor_um) * 1e-6
        self.leave_penalty = float(leave_penalty)
        self.skip_penalty = float(skip_penalty)
        self.observation_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, shape=(OBS_SIZE,),
                                                dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.view = LawView()
        self._loop = None

    # ------------------------------------------------------------- API
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        if self.random_path:
            self.waypoints = random_path(rng, self.start_um)
        x, y, yaw = self.start_um[0], self.start_um[1], 0.0
        if self.start == "random":
            x += float(rng.uniform(-10.0, 10.0))
            y += float(rng.uniform(-10.0, 10.0))
            yaw = float(rng.uniform(-math.pi / 4, math.pi / 4))
        cam = None
        if self.camera_spec is not None:
            rate, latency, noise = self.camera_spec
            cam = Camera(rate, latency, noise, seed=int(rng.integers(2**31)))
        y0 = self.model.straight_state(x * 1e-6, y * 1e-6, yaw)
        self._loop = LockstepLoop(self.model, self.swimmer_cfg, self.generator_cfg, camera=cam,
                                  y0=y0)
        self._g = Guidance(GuidanceSettings.for_rig(self.model.params,
                                                    self.generator_cfg.frequency_hz))
        self._g.set_waypoints(self.waypoints)
        self.view.reset()
        self._last = self._loop.next_odometry()
        self._expert = self._g.update(self._last[0] * 1e-9, self._last[1], self._last[2])
        self._poly = None
        self._progress = 0.0
        self._d = 0.0
        self._track = [self._last[1]]
        obs = self.view.observe(self._g, self._last[1], self._last[2])
        return obs, self._info()

    def _info(self) -> dict:
        """What reset and step report (the same keys)."""
        e = self._expert
        return {"t_s": self._last[0] * 1e-9, "waypoint_index": self._g.index,
                "reached": len(self._g.reached), "skipped": len(self._g.skipped),
                "cross_track_um": self._d * 1e6,
                "expert_action": 0.0 if e is None else self.view.action_of(e)}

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
        theta = self.view.heading(action)           # checked before anything moves
        stamp, _, _ = self._last
        self._loop.answer(stamp, theta)
        prev_t = self._last[0]
        reached0, skipped0 = len(self._g.reached), len(self._g.skipped)
        self._last = self._loop.next_odometry()
        t_ns, xy, yaw = self._last
        self._expert = self._g.update(t_ns * 1e-9, xy, yaw)
        avg = self._g.averaged()
        reward, left = 0.0, False
        if avg is not None:
            if self._poly is None:
                self._poly = Polyline(np.vstack([avg, self.waypoints]))
            s, self._d = self._along(avg)
            reward = ((s - self._progress) * 1e6
                      - self.w_ct * self._d * 1e6 * (t_ns - prev_t) * 1e-9)
            self._progress = s
            left = self._d > self.corridor_m
        reward += self.bonus * (len(self._g.reached) - reached0)
        reward -= self.skip_penalty * (len(self._g.skipped) - skipped0)
        if left:
            reward -= self.leave_penalty
        terminated = bool(self._g.done) or left
        truncated = t_ns * 1e-9 >= self.max_time_s and not terminated
        self._track.append(xy)
        obs = self.view.observe(self._g, xy, yaw)
        return obs, float(reward), terminated, bool(truncated), self._info()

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


def rollout(env: SwimmerTrackEnv, law, seed: int | None = None) -> dict:
    """One episode of ``law(obs) -> action``: its return, what it reached
    and how long it took."""
    obs, info = env.reset(seed=seed)
    ret, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([law(obs)], dtype=np.float32))
        ret += r
        steps += 1
        if term or trunc:
            break
    return {"return": ret, "steps": steps, "t_s": info["t_s"], "reached": info["reached"],
            "skipped": info["skipped"], "waypoints": len(env.waypoints),
            "completed": bool(term and env._g.done)}


def linear_episode(weights: list, path: str = "square", seed: int = 0,
                   max_time_s: float = 120.0) -> dict:
    """A study task (JSON in and out): one episode of the linear law
    (policy.linear_action) on the square, or on the random path and start
    pose of ``seed`` (path "random")."""
    from .policy import linear_action
    if path == "square":
        env = SwimmerTrackEnv(max_time_s=max_time_s)
    elif path == "random":
        env = SwimmerTrackEnv(waypoints="random", start="random", max_time_s=max_time_s)
    else:
        raise ValueError(f"path: 'square' or 'random', got {path!r}")
    w = np.asarray(weights, dtype=float)
    return rollout(env, lambda o: linear_action(w, o), seed=seed)


def _single_threaded(make, kwargs):
    """In a worker process: its BLAS on one thread (the copies already use
    every core; OpenBLAS's own threads would spin against them), then the
    environment."""
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1)
    return make(**kwargs)


def make_vector_env(n: int, asynchronous: bool = False, **kwargs) -> gym.vector.VectorEnv:
    """``n`` copies in one vector environment: synchronous (one process) or
    asynchronous (one worker process per copy, so copies use the cores)."""
    fns = [lambda: SwimmerTrackEnv(**kwargs) for _ in range(n)]
    if asynchronous:
        return gym.vector.AsyncVectorEnv([lambda: _single_threaded(SwimmerTrackEnv, kwargs)
                                          for _ in range(n)], context="spawn")
    return gym.vector.SyncVectorEnv(fns)


if "mml/SwimmerTrack-v0" not in gym.registry:
    gym.register(id="mml/SwimmerTrack-v0",
                 entry_point="mml_field_controller.learning:SwimmerTrackEnv")
