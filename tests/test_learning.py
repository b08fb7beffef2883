"""The learning environment (mml_field_controller.learning) and the
controller's law:=python:module.function: the same observation, action and
timing, so a law behaves the same in the environment and in the ROS rig."""

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64

from lockstep_helpers import odom_arrays, run_until, start_rig
from mml_field_controller.controller_node import ControllerNode
from mml_field_controller.learning import SQUARE, SwimmerTrackEnv, make_vector_env
from mml_field_controller.policy import aim_policy, observe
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


def test_gymnasiums_own_checker_passes():
    check_env(SwimmerTrackEnv(), skip_render_check=True)
    check_env(SwimmerTrackEnv(render_mode="rgb_array"))


def test_registered_rendered_and_strict_about_actions():
    """gymnasium.make finds it by id; rgb_array draws the path and the
    swimmer; reset's info has step's keys; a bad action is a clear error
    and changes nothing."""
    import gymnasium as gym
    env = gym.make("mml_field_controller.learning:mml/SwimmerTrack-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    assert obs.shape == (6,) and set(info) == {"t_s", "waypoint_index", "reached"}
    _, _, _, _, info2 = env.step(np.array([0.0], dtype=np.float32))
    assert set(info2) == set(info) and info2["t_s"] > info["t_s"]
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 5                              # something is drawn
    raw = env.unwrapped
    before = raw._last[0]
    for bad, what in ((np.array([math.nan]), "finite"), (np.zeros(2), "shape"),
                      (np.zeros((1, 1, 1)), "shape")):
        with pytest.raises(ValueError, match=what):
            raw.step(bad)
    assert raw._last[0] == before                     # nothing advanced
    with pytest.raises(ValueError, match="render_mode"):
        SwimmerTrackEnv(render_mode="human")
    with pytest.raises(RuntimeError, match="reset"):
        SwimmerTrackEnv().step(np.zeros(1))
    env.close()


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


def test_vectorised_copies_step_together():
    venv = make_vector_env(2)
    obs, _ = venv.reset(seed=1)
    assert obs.shape == (2, 6)
    obs, rew, term, trunc, _ = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert obs.shape == (2, 6) and rew.shape == (2,)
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


@pytest.mark.parametrize("law", ["python:test_learning.raising_law",
                                 "python:test_learning.nan_law"])
def test_a_law_that_fails_turns_the_field_off_and_the_node_lives(ros, law):
    ctl = ros.add(ControllerNode(context=ros.context, parameter_overrides=[
        Parameter("law", value=law), Parameter("waypoints", value=[100e-6, 0.0])]))
    n = ros.node("probe")
    headings = []
    n.create_subscription(Float64, names.HEADING, lambda m: headings.append(m.data), qos.COMMAND)
    op = n.create_publisher(Odometry, names.HEAD_ODOM, qos.STATE)
    assert ros.spin_until(lambda: op.get_subscription_count() > 0)
    for k in range(20):
        op.publish(make_odometry([5e-6, 0.0], 0.0, [0, 0], 0.0, stamp=ns_to_time(k * 10**7)))
    assert ros.spin_until(lambda: len(headings) >= 20)
    assert all(math.isnan(h) for h in headings)              # the safe state, every time
    assert ctl.core.law_errors >= 19 and ctl.core.level()[0] == 2     # ERROR
    assert ctl.core.state == "following"                          # alive, and still asking


def test_a_law_that_cannot_be_loaded_is_refused_at_start(ros):
    with pytest.raises(ValueError, match="cannot load"):
        ControllerNode(context=ros.context, parameter_overrides=[
            Parameter("law", value="python:no_such_module.law")])


def test_observe_is_the_documented_vector():
    o = observe([5e-6, 0.0], math.pi / 2, SQUARE, 0)
    assert o.dtype == np.float32 and o.shape == (6,)
    assert np.allclose(o, [100.0, 0.0, 100.0, 100.0, 0.0, 1.0], atol=1e-5)
    assert np.allclose(observe([0, 0], 0.0, SQUARE, 4)[:4], 0.0)
