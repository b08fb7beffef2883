"""The coil system (mml_field_controller.coilsys): the field of a loop
against its closed forms, Helmholtz uniformity, Maxwell's equations, the
backward model and its limits, the amplifiers against the linear loop's
analytic response, voltage saturation, heating and derating, the safe stop,
and the coil-set file."""

import json
import math

import numpy as np
import pytest

from mml_field_controller import coilsys as cs
from mml_field_controller.coilsys import MU0, Coil, CoilDriver


def _loop(a=0.05, n=100):
    return Coil("c", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), a, n, 1.0, 1e-3)


def test_on_axis_field_is_the_textbook_formula():
    a, n = 0.05, 100
    c = _loop(a, n)
    for z in (0.0, 0.01, 0.05, 0.2):
        want = MU0 * n * a ** 2 / (2 * (a ** 2 + z ** 2) ** 1.5)
        # on the axis exactly, and a hair off it through the elliptic-integral branch
        assert c.field_per_amp([0.0, 0.0, z])[2] == pytest.approx(want, rel=1e-12)
        assert c.field_per_amp([1e-7 * a, 0.0, z])[2] == pytest.approx(want, rel=1e-9)


def test_far_field_is_a_dipole():
    """Far away the loop is a dipole of moment m = N I pi a^2."""
    a = 0.01
    c = _loop(a, 1)
    m = math.pi * a ** 2
    for x in ([2.0, 0.0, 0.0], [1.0, 0.5, 1.3]):
        x = np.array(x)
        r = np.linalg.norm(x)
        dip = MU0 / (4 * math.pi) * (3 * x * (m * x[2]) / r ** 5 - np.array([0, 0, m]) / r ** 3)
        np.testing.assert_allclose(c.field_per_amp(x), dip, rtol=2e-4, atol=0)


def test_field_is_divergence_and_curl_free():
    """Away from the wire: div B = 0 and curl B = 0 to rounding of the
    differences (relative to |grad B|)."""
    s = cs.helmholtz()
    i = np.linspace(-3, 4, len(s.coils))
    for x in ([0.0, 0.0, 0.0], [0.004, -0.006, 0.003], [0.02, 0.01, -0.015]):
        G = s.gradient(x, i)
        scale = np.abs(G).max()
        assert abs(np.trace(G)) <= 1e-6 * scale
        assert np.abs(G - G.T).max() <= 1e-6 * scale


def test_helmholtz_is_uniform_to_fourth_order():
    """A Helmholtz pair's field falls off as (r/R)^4 near the centre: the
    deviation at r and 2r differ by 16x, and stays below 0.5 % over the
    20 mm workspace."""
    s = cs.helmholtz()
    i = np.zeros(len(s.coils))
    i[4:6] = 1.0                                   # the z pair, R = 40 mm
    b0 = s.field([0, 0, 0], i)[2]
    dev = [abs(s.field([0, 0, z], i)[2] / b0 - 1) for z in (2e-3, 4e-3)]
    assert dev[1] / dev[0] == pytest.approx(16, rel=0.02)
    assert abs(s.field([0, 0, 10e-3], i)[2] / b0 - 1) < 5e-3
    # and the Helmholtz formula (4/5)^(3/2) mu0 N I / R at the centre
    assert b0 == pytest.approx((4 / 5) ** 1.5 * MU0 * 200 / 0.04, rel=1e-9)


@pytest.mark.parametrize("name", ["helmholtz", "emns8"])
def test_backward_model_makes_the_field_and_says_when_it_cannot(name):
    s = cs.load_coilset(name)
    want = np.array([0.01, 0.01, 0.0])              # the paper's field
    r = s.currents_for(want)
    assert r["reachable"] and r["error_t"] < 1e-9 and np.all(np.abs(r["currents_a"]) <= s.i_max_a)
    np.testing.assert_allclose(s.field([0, 0, 0], r["currents_a"]), want, atol=1e-12)
    # ten times the reach along x: refused, with the error and saturated currents
    big = s.reachable_magnitude([1, 0, 0])
    r = s.currents_for([10 * big, 0, 0])
    assert not r["reachable"] and r["saturated"] and r["error_t"] > 5 * big
    # the reach is what the bounded currents make, no more
    r = s.currents_for([big * 0.999, 0, 0])
    assert r["reachable"]


def test_emns8_makes_a_gradient_helmholtz_cannot():
    """The eight-coil system makes a field and an off-diagonal gradient
    (dBx/dy) at the centre together; coaxial pairs (Helmholtz, each coil on
    its own amplifier) make diagonal gradients only, so the backward model
    says the request is out of reach."""
    g = np.array([0.0, 0.05, 0.0, 0.0, 0.0])        # dBx/dy = 50 mT/m
    s8 = cs.emns8()
    e = s8.currents_for([0.005, 0.0, 0.0], gradient=g)
    G = s8.gradient([0, 0, 0], e["currents_a"])
    assert e["reachable"] and np.allclose([G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2]], g,
                                          atol=1e-6)
    sh = cs.helmholtz()
    h = sh.currents_for([0.005, 0.0, 0.0], gradient=g)
    assert not h["reachable"] and h["gradient_error_t_per_m"] == pytest.approx(0.05, rel=1e-3)
    # a diagonal one (anti-Helmholtz x pair) it makes
    d = sh.currents_for([0.005, 0.0, 0.0], gradient=[0.05, 0, 0, -0.025, 0])
    assert d["reachable"]


def test_the_current_loop_follows_the_linear_theory():
    """Unsaturated, each coil's current follows its setpoint through a
    first-order loop of the bandwidth (pole-zero cancelling PI), plus the
    half-sample delay of a held output: ratio 1/sqrt(1 + (w/wc)^2), phase
    -atan(w/wc) - w dt/2, at 8 and 50 Hz (and 200 Hz)."""
    s = cs.helmholtz()
    wc = 2 * math.pi * s.bandwidth_hz
    for r in cs.frequency_response(s, [8.0, 50.0, 200.0], samples=256):
        w = 2 * math.pi * r["frequency_hz"]
        dt = 1 / r["frequency_hz"] / 256
        assert r["ratio"] == pytest.approx(1 / math.sqrt(1 + (w / wc) ** 2), abs=2e-3)
        assert r["phase_rad"] == pytest.approx(-math.atan(w / wc) - w * dt / 2, abs=5e-3)


def test_voltage_limit_caps_the_amplitude():
    """With a 4 V amplifier the first harmonic of a coil's current at 200 Hz
    cannot exceed that of a +-V_max square wave through the coil,
    (4 / pi) V_max / |R + j w L|; saturated, it reaches it (bang-bang); the
    produced field falls short of the command."""
    s = cs.helmholtz()
    weak = cs.CoilSet("weak", s.coils, i_max_a=8.0, v_max_v=4.0)
    r = cs.frequency_response(weak, [200.0], samples=128, offset_t=(0.0, 0.0))[0]
    c = s.coils[2]                                   # the y pair carries the oscillation
    w = 2 * math.pi * 200.0
    i_cap = 4.0 / math.hypot(c.resistance_ohm, w * c.inductance_h)
    b_per_a = weak.actuation([0, 0, 0])[1, 2:4].sum()
    cap = 4 / math.pi * i_cap * b_per_a
    assert r["voltage_limited"] and r["ratio"] * 0.01 <= cap * 1.005
    assert r["ratio"] * 0.01 == pytest.approx(cap, rel=0.02) and r["ratio"] < 0.9


def test_heating_derates_and_warns_before_the_limit():
    """A field beyond what the thermal mass sheds: the temperature rises,
    above t_warn the current limit derates (status says so), and the coil
    never passes t_max."""
    s = cs.helmholtz()
    hot = cs.CoilSet("hot", tuple(Coil(c.name, c.centre_m, c.axis, c.radius_m, c.turns,
                                       c.resistance_ohm, c.inductance_h, 2.0, 5.0)
                                  for c in s.coils), i_max_a=8.0, v_max_v=48.0)
    d = CoilDriver(hot)
    warned_at = None
    for k in range(3000):                           # 30 s at 100 Hz, 20 mT along x
        d.apply([0.02, 0.0], 0.01)
        st = d.status()
        if st["derating"] and warned_at is None:
            warned_at = k
        assert st["max_temperature_c"] < hot.t_max_c
    assert warned_at is not None and st["current_limit_a"] < hot.i_max_a
    assert st["error_t"] > 0 and d.unreachable > 0    # the field it can no longer make
    # the energy balance: heat in = i^2 R integrated
    assert d.energy_j > 0


def test_currents_ramp_to_zero_within_v_max_when_the_command_stops():
    s = cs.helmholtz()
    d = CoilDriver(s)
    for _ in range(50):
        d.apply([0.01, 0.01], 0.01)
    assert np.abs(d.i).max() > 2.0
    t = 0.0
    while np.abs(d.i).max() > 1e-3 and t < 1.0:
        d.apply([0.0, 0.0], 0.001)
        assert np.all(np.abs(d.v) <= s.v_max_v + 1e-9)
        t += 0.001
    # L I / V_max ~ 0.5 ms plus the loop's settling: well inside a heading timeout
    assert t < 0.05


def test_coil_file_round_trip_and_bad_files(tmp_path):
    s = cs.emns8()
    f = tmp_path / "c.json"
    f.write_text(json.dumps(s.to_dict()))
    t = cs.load_coilset(str(f))
    assert t.names == s.names and np.allclose(t.actuation([0, 0, 0]), s.actuation([0, 0, 0]))
    bad = {"name": "x", "coils": [{"name": "a", "centre_m": [0, 0, 0], "axis": [0, 0, 0],
                                   "radius_m": 0.01, "turns": 10, "resistance_ohm": 1.0}]}
    f.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="axis"):
        cs.load_coilset(str(f))
    f.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        cs.load_coilset(str(f))
    with pytest.raises(ValueError, match="not a preset"):
        cs.load_coilset(str(tmp_path / "missing.json"))
    # geometry-derived inductance and resistance
    c = cs.coil_from_dict({"name": "g", "centre_m": [0, 0, 0], "axis": [1, 0, 0],
                           "radius_m": 0.05, "turns": 100, "wire_diameter_m": 1e-3})
    # (round winding of radius a/10 by default, current spread evenly: -7/4)
    assert c.inductance_h == pytest.approx(MU0 * 1e4 * 0.05 * (math.log(80) - 1.75))
    assert c.resistance_ohm == pytest.approx(1.72e-8 * 100 * 2 * math.pi * 0.05 / (math.pi * 0.25e-6))


def test_windings_hold_their_copper_and_do_not_intersect():
    """The presets as built: each winding holds its copper (fill <= 0.7,
    the hexagonal packing bound is 0.907) and no two windings touch
    (clearance > 2 mm).  The clearance is exact on known geometry
    (coaxial: spacing - b1 - b2; concentric coplanar: |a1 - a2| - b1 - b2),
    and a coil file whose copper cannot fit, or whose windings cross, is
    refused with a reason."""
    from mml_field_controller import coilset
    for s in (cs.helmholtz(), cs.emns8()):
        assert all(0.5 < c.copper_fill <= 0.7 for c in s.coils), s.name
        gaps = [coilset.winding_gap(a, b) for i, a in enumerate(s.coils) for b in s.coils[i + 1:]]
        assert min(gaps) > 2e-3, (s.name, min(gaps))

    def coil(name, centre, axis, a, b, turns=100, d=0.5e-3):
        return cs.coil_from_dict({"name": name, "centre_m": centre, "axis": axis,
                                  "radius_m": a, "turns": turns, "wire_diameter_m": d,
                                  "winding_radius_m": b})
    c1 = coil("a", [0, 0, 0], [0, 0, 1], 0.05, 0.004)
    c2 = coil("b", [0, 0, 0.03], [0, 0, 1], 0.05, 0.005)
    assert coilset.winding_gap(c1, c2) == pytest.approx(0.03 - 0.009, abs=1e-9)
    c3 = coil("c", [0, 0, 0], [0, 0, -1], 0.03, 0.005)
    assert coilset.winding_gap(c1, c3) == pytest.approx(0.02 - 0.009, abs=1e-9)
    with pytest.raises(ValueError, match="intersect"):
        cs.CoilSet("crossed", (c1, coil("d", [0, 0, 0.008], [0, 0, 1], 0.05, 0.005)))
    with pytest.raises(ValueError, match="do not fit"):
        coil("fat", [0, 0, 0], [1, 0, 0], 0.05, 0.004, turns=500, d=1e-3)


# ------------------------------------------------------------------ in the rig
def test_the_loop_reaches_the_square_through_helmholtz_coils():
    """The closed loop (offline, the nodes' objects) with the field made by
    the Helmholtz set's actual currents: every waypoint in order and issue
    17's targets, the coils cool and within limits."""
    from mml_field_controller.guidance import GuidanceSettings
    from mml_field_controller.loop import closed_loop, rig_configs
    from mml_field_controller.tracking import measure
    from mml_sim.model import ChainModel
    from mml_sim.model.params import table1
    from test_tracking import SQ, check_targets
    m = ChainModel(table1())
    r = closed_loop(m, SQ, GuidanceSettings.for_rig(m.params, 8.0),
                    *rig_configs(feedback_rate_hz=25.0, coil_model="helmholtz"), t_end=170.0,
                    y0=m.straight_state(-20e-6, 0.0, 0.0), stop_when_done=False)
    check_targets(measure(r["t"], r["xy"], SQ, period=0.125, tolerance_m=5e-6))
    st = r["coils"].status()
    assert st["unreachable"] == 0 and st["max_temperature_c"] < 30.0
    assert max(abs(i) for i in st["currents_a"]) < 1e-3       # off at the end


def test_generator_with_a_coil_model_in_lockstep(ros):
    """coil_model:=helmholtz: the lockstep rig steers through the coils
    exactly as the offline loop does (1e-9 m), and the generator publishes
    the setpoints, the currents (JointState, coil names) and the produced
    field (MagneticField), with temperatures and power in /diagnostics."""
    from sensor_msgs.msg import JointState, MagneticField
    from mml_msgs_py import names, qos
    from lockstep_helpers import assert_equals_offline, run_until, start_rig
    wp = np.array([[60, 0], [60, 40]]) * 1e-6
    T = 8.0
    got = {"cur": [], "set": [], "B": []}
    sw, gen, ctl, odom = start_rig(ros, t_end=T, waypoints=wp,
                                   generator={"coil_model": "helmholtz"})
    probe = ros.node("coil_probe")
    probe.create_subscription(JointState, names.COIL_CURRENTS, got["cur"].append, qos.READER)
    probe.create_subscription(JointState, names.COIL_SETPOINTS, got["set"].append, qos.READER)
    probe.create_subscription(MagneticField, names.FIELD_PRODUCED, got["B"].append, qos.READER)
    run_until(ros, sw, T)
    assert_equals_offline(odom, wp, T, ros=ros, coil_model="helmholtz")
    assert ros.spin_until(lambda: len(got["B"]) > 20 and len(got["cur"]) > 20, 10)
    m = got["cur"][-1]
    assert list(m.name) == ["x+", "x-", "y+", "y-", "z+", "z-"] and len(m.effort) == 6
    assert max(abs(v) for v in m.effort) > 1.0                 # amps, the paper's field
    b = got["B"][-1].magnetic_field
    assert 0.005 < math.hypot(b.x, b.y) < 0.02 and abs(b.z) < 1e-9
    v = gen.core._coil_values()
    assert v["coil_set"] == "helmholtz" and v["power_w"] > 0 and v["unreachable"] == 0


def test_a_bad_coil_model_is_refused_at_start(ros):
    from mml_field_controller.field_generator_node import SPECS
    assert SPECS["coil_model"].check("helmholtz") is None
    assert "not a preset" in SPECS["coil_model"].check("/nonexistent.json")


def test_mml_coils_cli(tmp_path):
    """--write-preset prints a coil-set file that loads back as the preset;
    the plots and summary are written; a bad coil set exits 2 with one line."""
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "mml_field_controller.coilsys", "--write-preset",
                        "helmholtz"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    f = tmp_path / "h.json"
    f.write_text(r.stdout)
    assert cs.load_coilset(str(f)).to_dict() == cs.helmholtz().to_dict()
    bad = subprocess.run([sys.executable, "-m", "mml_field_controller.coilsys", "--coils",
                          str(tmp_path / "nope.json")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "mml-coils:" in bad.stderr


def test_lockstep_frames_wait_for_the_heads_position():
    """With a coil model the emitter serves a frame only once the head
    position of the odometry it names is in, and makes the field there: a
    field gradient of emns8 shows in what is sent."""
    from mml_field_controller.coil import FieldSource, SampleEmitter, SourceSettings
    d = CoilDriver(cs.emns8())
    em = SampleEmitter(FieldSource(SourceSettings("oscillating")), d)
    assert em.ready(-1) and not em.ready(0)
    em.position(0, (2e-3, 1e-3))
    assert em.ready(0)
    em.on_frame(0, 0)
    np.testing.assert_array_equal(d.point, [2e-3, 1e-3, 0.0])
    np.testing.assert_allclose(d.A, cs.emns8().actuation([2e-3, 1e-3, 0.0]))


def test_wall_mode_generator_drives_the_coils(ros):
    """Wall mode with coil_model:=emns8: mml/field carries the field the
    currents make (the paper's 10 mT along x after the loops settle), and
    the currents are published with the coil names."""
    from geometry_msgs.msg import Vector3
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from mml_field_controller.field_generator_node import FieldGeneratorNode
    from mml_msgs_py import names, qos
    gen = ros.add(FieldGeneratorNode(context=ros.context, parameter_overrides=[
        Parameter("mode", value="constant"), Parameter("coil_model", value="emns8"),
        Parameter("output_rate_hz", value=200.0)]))
    fields, cur = [], []
    probe = ros.node("wall_probe")
    probe.create_subscription(Vector3, names.FIELD, fields.append, qos.READER)
    probe.create_subscription(JointState, names.COIL_CURRENTS, cur.append, qos.READER)
    assert ros.spin_until(lambda: len(fields) > 40 and len(cur) > 40, 20)
    b = fields[-1]
    assert b.x == pytest.approx(0.01, rel=1e-3) and b.y == pytest.approx(0.01, rel=1e-3)
    assert list(cur[-1].name) == [f"c{k}" for k in range(8)]
    assert gen.core._coil_values()["max_current_a"] > 1.0


def test_the_coil_limits_act_on_the_field_in_space():
    """CoilLimits takes fields of 3 components: |B| clamped and the slew
    rate limited on the vector in space, the command's components back;
    a planar command is the same field with z = 0."""
    from mml_field_controller.coil import CoilLimits
    c = CoilLimits(0.01, 1.0)
    B = c.apply([0.0, 0.0, 0.05], 1.0)              # over |B|: clamped along z
    assert B.shape == (3,) and np.allclose(B, [0, 0, 0.01]) and c.clamped == 1
    B = c.apply([0.01, 0.0, 0.0], 1e-3)             # a step of 0.014 T: slew-limited
    assert np.linalg.norm(B - [0, 0, 0.01]) == pytest.approx(1e-3)
    assert c.slew_limited == 1
    B2 = c.apply([0.01, 0.0], 1.0)                  # planar: 2 components back
    assert B2.shape == (2,) and np.allclose(c.B3, [0.01, 0.0, 0.0])


def test_emns8_makes_a_conical_field_in_space():
    """The eight-coil system's driver follows the generator's conical mode
    (a field in space, 5 mT along (1, 0, 1), 5 mT turning about it at 2 Hz):
    the field its actual currents make tracks the wanted one within 2 % of
    |B|, z included."""
    from mml_field_controller.coil import FieldSource, SourceSettings
    src = FieldSource(SourceSettings(mode="conical", b_par_t=0.005, b_perp_t=0.005,
                                     frequency_hz=2.0, axis=(1.0, 0.0, 1.0)))
    assert src.dims == 3
    d = CoilDriver(cs.emns8())
    dt, err, zs = 1e-3, [], []
    want_prev = src(0.0)
    for k in range(1, 1001):
        got = d.apply(want_prev, dt)
        if k > 200:                                # after the current loops settle
            err.append(np.linalg.norm(got - src((k - 1) * dt)))
            zs.append(got[2])
        want_prev = src(k * dt)
    assert got.shape == (3,)
    assert max(err) < 0.02 * np.linalg.norm(want_prev)
    assert max(zs) > 3e-3 and d.unreachable == 0


def test_the_emitter_sends_the_conical_field_in_space_and_zero_in_space_on_a_fault():
    """Lockstep: the conical mode's batches have 3 components (the value and
    its rate), a fault's zero batch is zero in space."""
    from mml_field_controller.coil import CoilLimits, FieldSource, SampleEmitter, SourceSettings
    src = FieldSource(SourceSettings(mode="conical", axis=(0.0, 0.0, 1.0)))
    em = SampleEmitter(src, CoilLimits(0.05, 1e3))
    batches = em.on_frame(0, -1)
    t = np.concatenate([b[0] for b in batches])
    B = np.vstack([b[1] for b in batches])
    dB = np.vstack([b[2] for b in batches])
    assert len(t) > 10 and B.shape[1] == 3 and dB.shape[1] == 3
    assert np.allclose(B[:, 2], 0.01) and np.abs(B[:, :2]).max() > 0.005
    assert np.allclose(B[3], src(t[3] * 1e-9))
    _, Z, dZ = em.zero_batch()
    assert Z.shape[1] == 3 and not Z.any() and not dZ.any()
