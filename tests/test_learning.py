"""The learning environment (mml_field_controller.learning) and the
controller's law:=python:module.function: the same observation, action and
timing, so a law behaves the same in the environment and in the ROS rig."""

import math
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64

from lockstep_helpers import odom_arrays, run_until, start_rig
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.guidance import Guidance
from mml_field_controller.learning import SQUARE, SwimmerTrackEnv, make_vector_env, rollout
from mml_field_controller.policy import (LENGTH_SCALE_M, MAX_TURN_RAD, OBS_SIZE, LawView,
                                         aim_policy)
from mml_msgs_py import names, qos
from mml_msgs_py.convert import make_odometry
from mml_msgs_py.codecs import ns_to_time
from rclpy.parameter import Parameter

CALLS = {"n": 0}


def raising_law(obs):
    CALLS["n"] += 1
    raise RuntimeError("no idea")


def nan_law(obs):
    return math.nan


def too_far_law(obs):
    return 1.5


INFOS: list = []


def info_law(obs, info):
    INFOS.append(dict(info))
    return 0.0


def test_gymnasiums_own_checker_passes_without_a_warning():
    """Gymnasium's checker on the registered environment (made by id, so it
    also tries the other render modes), with every warning an error."""
    import gymnasium as gym
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("mml/SwimmerTrack-v0", render_mode="rgb_array").unwrapped)
        check_env(gym.make("mml/SwimmerTrack-v0").unwrapped, skip_render_check=True)


def test_registered_rendered_and_strict_about_actions():
    """gymnasium.make finds it by id; rgb_array draws the path and the
    swimmer; reset's info has step's keys; a bad action (NaN, outside
    [-1, 1], not one number) is a clear error and changes nothing."""
    import gymnasium as gym
    env = gym.make("mml_field_controller.learning:mml/SwimmerTrack-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    assert obs.shape == (OBS_SIZE,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0
    assert set(info) == {"t_s", "waypoint_index", "reached", "skipped", "cross_track_um",
                         "expert_action"}
    _, _, _, _, info2 = env.step(np.array([0.0], dtype=np.float32))
    assert set(info2) == set(info) and info2["t_s"] > info["t_s"]
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 5                              # something is drawn
    raw = env.unwrapped
    before = raw._last[0]
    for bad, what in ((np.array([math.nan]), "finite"), (np.zeros(2), "shape"),
                      (np.zeros((1, 1, 1)), "shape"), (np.array([1.01]), "outside"),
                      (-3.0, "outside"), ("0.5", "number")):
        with pytest.raises(ValueError, match=what):
            raw.step(bad)
    assert raw._last[0] == before                     # nothing advanced
    with pytest.raises(ValueError, match="render_mode"):
        SwimmerTrackEnv(render_mode="human")
    with pytest.raises(ValueError, match="start"):
        SwimmerTrackEnv(start="anywhere")
    with pytest.raises(ValueError, match="random"):
        SwimmerTrackEnv(waypoints="circle")
    with pytest.raises(RuntimeError, match="reset"):
        SwimmerTrackEnv().step(np.zeros(1))
    env.close()


def test_the_corner_law_earns_a_positive_return_and_completes_the_square():
    """The reward's scale is sound: the corner law (info's expert_action,
    the controller's default law in this action space) reaches all four
    corners in order with a positive return (~ the path's length in um);
    swimming straight on (action 0) leaves the corridor: terminated early,
    with the penalty, before reaching anything."""
    env = SwimmerTrackEnv(max_time_s=120.0)
    obs, info = env.reset(seed=0)
    ret, reached = 0.0, []
    while True:
        obs, r, term, trunc, info = env.step(np.array([info["expert_action"]], np.float32))
        ret += r
        reached.append(info["reached"])
        if term or trunc:
            break
    assert term and not trunc and info["reached"] == 4 and info["skipped"] == 0
    assert [g.index for g in [env._g]] == [4] and [k for k, *_ in env._g.reached] == [0, 1, 2, 3]
    assert 300.0 < ret < 500.0, ret
    straight = rollout(SwimmerTrackEnv(max_time_s=120.0), lambda o: 0.0, seed=0)
    assert not straight["completed"] and straight["reached"] == 0
    assert straight["t_s"] < 60.0 and straight["return"] < 0.0


def test_random_paths_and_starts_are_seeded_and_differ():
    env = SwimmerTrackEnv(waypoints="random", start="random")
    o1, _ = env.reset(seed=5)
    w1, y1 = env.waypoints.copy(), env._last[1].copy()
    o2, _ = env.reset(seed=5)
    assert np.array_equal(w1, env.waypoints) and np.array_equal(o1, o2)
    env.reset(seed=6)
    assert not np.array_equal(w1, env.waypoints) and not np.array_equal(y1, env._last[1])
    gaps = np.hypot(*np.diff(np.vstack([[0.0, 0.0], env.waypoints]), axis=0).T)
    assert 2 <= len(env.waypoints) <= 4 and np.all(gaps[1:] >= 60e-6 - 1e-12)
    assert np.all(gaps[1:] <= 150e-6 + 1e-12)


def test_the_view_is_the_documented_vector():
    """LawView at the head (5, 0) um pointing +y, the square's first corner
    at (105, 0): 100 um to the body's right; the next corner (105, 100)
    100 um ahead and 100 um right; the raw and commanded headings along
    the body; no waypoint done yet.  An action of 1 turns the axis by
    MAX_TURN_RAD to the left of the body."""
    g = Guidance()
    g.set_waypoints(SQUARE)
    g.update(0.0, [5e-6, 0.0], math.pi / 2)
    v = LawView()
    o = v.observe(g, [5e-6, 0.0], math.pi / 2)
    assert o.dtype == np.float32 and o.shape == (OBS_SIZE,)
    s = 1e-6 / LENGTH_SCALE_M
    assert np.allclose(o, [0, -100 * s, 100 * s, -100 * s, 0, 1, 0, 1, 0, 0], atol=1e-6)
    assert v.heading(1.0) == pytest.approx(math.pi / 2 + MAX_TURN_RAD)
    assert v.action_of(math.pi / 2 - MAX_TURN_RAD / 2) == pytest.approx(-0.5)
    o = v.observe(g, [5e-6, 0.0], math.pi / 2)
    assert o[7] == pytest.approx(math.cos(MAX_TURN_RAD)) and o[8] == pytest.approx(1.0)


def test_stable_baselines3s_checker_passes_without_a_warning():
    """Optional: Stable-Baselines3 pulls torch (~3 GB), so CI has not got
    it; where it is installed, its own checker passes without a single
    warning (bounded, normalised spaces, float32, reset/step contracts)."""
    pytest.importorskip("stable_baselines3", reason="optional: pip install stable-baselines3")
    import warnings
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        sb3_check_env(SwimmerTrackEnv(waypoints="random", start="random"), warn=True)
    assert not [str(w.message) for w in got if "stable_baselines3" in w.filename], got


def test_the_trained_example_law_completes_the_square():
    """learned_square.policy (CMA-ES, tools/train_cma.py): every corner in
    order, nothing skipped, within the episode."""
    from mml_field_controller import learned_square
    r = rollout(SwimmerTrackEnv(max_time_s=120.0), learned_square.policy, seed=0)
    assert r["completed"] and r["reached"] == 4 and r["skipped"] == 0, r
    assert r["return"] > 300.0, r


def test_the_trained_law_in_the_lockstep_rig_reaches_the_corners_in_order(ros):
    """The same law loaded by the controller node (law:=python:...), the
    rig in lockstep at the environment's feedback rate: the four corners
    in order."""
    T = 90.0
    sw, gen, ctl, odom = start_rig(
        ros, t_end=T, waypoints=SQUARE,
        swimmer={"initial_x_m": -20e-6, "publish_rate_hz": 25.0},
        controller_params={"law": "python:mml_field_controller.learned_square.policy"})
    assert ros.spin_until(lambda: ctl.core.guidance.done or sw.sim_ns >= int(T * 1e9), 300)
    g = ctl.core.guidance
    assert [k for k, *_ in g.reached] == [0, 1, 2, 3] and not g.skipped
    assert ctl.core.law_errors == 0


def test_deterministic_under_a_seed_with_camera_noise():
    def run(seed):
        env = SwimmerTrackEnv(camera=(30.0, 0.05, 1e-6))
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(60):
            obs, r, *_ = env.step(np.array([aim_policy(obs)], dtype=np.float32))
            out.append(np.r_[obs, r])
        return np.concatenate(out)
    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("asynchronous", [False, True])
def test_vectorised_copies_step_together(asynchronous):
    """Copies in one process or in worker processes (asynchronous): the
    same start, the same step."""
    venv = make_vector_env(2, asynchronous=asynchronous)
    obs, _ = venv.reset(seed=1)
    assert obs.shape == (2, OBS_SIZE)
    obs, rew, term, trunc, _ = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert obs.shape == (2, OBS_SIZE) and rew.shape == (2,)
    assert np.array_equal(obs[0], obs[1])           # no camera: the same start, the same step
    venv.close()


def test_a_law_runs_the_same_in_the_environment_and_in_the_rig(ros):
    """law:=python:mml_field_controller.policy.aim_policy in the lockstep rig
    (three nodes) and the same callable in the environment: the same head
    odometry at every stamp.  (To 1e-8 m: the two integrate in different
    stretches, which differ at rounding level, ~1e-20 m, and this law's
    float32 observation of an aliased stroke amplifies a last bit.)"""
    T = 6.0
    sw, gen, ctl, odom = start_rig(
        ros, t_end=T, waypoints=SQUARE, swimmer={"initial_x_m": -20e-6},
        controller_params={"law": "python:mml_field_controller.policy.aim_policy"})
    run_until(ros, sw, T)
    env = SwimmerTrackEnv(feedback_rate_hz=50.0)
    obs, _ = env.reset(seed=0)
    env_odom = [env._last]
    while env._last[0] < int(T * 1e9):
        obs, *_ = env.step(np.array([aim_policy(obs)], dtype=np.float32))
        env_odom.append(env._last)
    assert ros.spin_until(lambda: len(odom) >= len(env_odom) - 1, 10)
    t, xy = odom_arrays(odom)
    et = np.array([o[0] for o in env_odom])
    exy = np.array([o[1] for o in env_odom])
    n = min(len(t), len(et))
    assert n > 250 and np.array_equal(t[:n], et[:n])
    assert np.abs(xy[:n] - exy[:n]).max() <= 1e-8
    assert ctl.core.law_errors == 0


def _controller_fed(ros, law: str, n_odometry: int):
    """A controller node with ``law`` and one waypoint, fed ``n_odometry``
    odometry messages 10 ms apart at rest; (the node, the headings it
    answered)."""
    ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter("law", value=law), Parameter("waypoints", value=[100e-6, 0.0])]))
    n = ros.node("probe")
    headings = []
    n.create_subscription(Float64, names.HEADING, lambda m: headings.append(m.data), qos.COMMAND)
    op = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    assert ros.spin_until(lambda: op.get_subscription_count() > 0)
    for k in range(n_odometry):
        op.publish(make_odometry([5e-6, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(k * 10**7)))
    assert ros.spin_until(lambda: len(headings) >= n_odometry)
    return ctl, headings


@pytest.mark.parametrize("law", ["python:test_learning.raising_law",
                                 "python:test_learning.nan_law",
                                 "python:test_learning.too_far_law"])
def test_a_law_that_fails_turns_the_field_off_and_the_node_lives(ros, law):
    ctl, headings = _controller_fed(ros, law, 20)
    assert all(math.isnan(h) for h in headings)              # the safe state, every time
    assert ctl.core.law_errors >= 19 and ctl.core.level()[0] == 2     # ERROR
    assert ctl.core.state == "following"                          # alive, and still asking


def test_a_law_of_two_arguments_gets_time_step_and_reset(ros):
    """law(obs, info): the controller passes the odometry's time, the time
    since the law's last call and reset=True on a path's first call only."""
    INFOS.clear()
    ctl, headings = _controller_fed(ros, "python:test_learning.info_law", 10)
    assert len(INFOS) == 10 and ctl.core.law_errors == 0
    assert [i["reset"] for i in INFOS] == [True] + [False] * 9
    assert [i["t_s"] for i in INFOS] == pytest.approx([k * 0.01 for k in range(10)])
    assert [i["dt_s"] for i in INFOS] == pytest.approx([0.0] + [0.01] * 9)
    assert all(i["waypoint_index"] == 0 for i in INFOS)
    assert headings == pytest.approx([0.0] * 10)      # action 0: along the (straight) body


def test_a_law_that_cannot_be_loaded_is_refused_at_start(ros):
    with pytest.raises(ValueError, match="cannot load"):
        ControllerNode(context=ros.context, parameter_overrides=[
            Parameter("law", value="python:no_such_module.law")])


