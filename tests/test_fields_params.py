"""Waveforms (eqs. 11, 13-15), parameter validation and the presets."""

import json
import math

import numpy as np
import pytest

from mml_sim import fields
from mml_sim.model import SwimmerParams, load_params, preset
from mml_sim.model.params import (TABLE1, _ej_core, _ej_multilayer, central_joint, multilayer,
                                  table1, two_link)


def test_oscillating_is_eq11():
    w = fields.Oscillating(0.01, 0.02, 8.0)
    for t in (0.0, 0.01, 0.3):
        assert np.allclose(w(t), [0.01, 0.02 * math.sin(2 * math.pi * 8 * t)])
    assert w.period == pytest.approx(0.125)


def test_rotating_axis_is_eqs13_14():
    w = fields.RotatingAxis(0.01, 0.01, 8.0, T_max=40.0)
    t = 3.3
    th = 2 * math.pi * t / 40.0
    e = np.array([math.cos(th), math.sin(th)])
    ep = np.array([-math.sin(th), math.cos(th)])
    assert np.allclose(w(t), 0.01 * e + 0.01 * math.sin(2 * math.pi * 8 * t) * ep)


def test_abrupt_turn_is_eq15():
    w = fields.AbruptTurn(T_max=10.0)
    assert fields.turn_heading(0.0, 10) == pytest.approx(0.0, abs=1e-10)
    assert fields.turn_heading(10.0, 10) == pytest.approx(math.pi / 2, abs=1e-10)
    assert fields.turn_heading(5.0, 10) == pytest.approx(math.pi / 4)
    B = w(10.0 - 1 / 32)   # sin(w t) = -1 at this t for 8 Hz
    assert np.linalg.norm(B) == pytest.approx(math.sqrt(2) * 0.01, rel=1e-6)


@pytest.mark.parametrize("w", [fields.Oscillating(0.01, 0.01, 8.0),
                               fields.RotatingAxis(T_max=4.0), fields.AbruptTurn(T_max=2.0),
                               fields.Constant(0.01, 0.0)])
def test_rates_match_finite_differences(w):
    for t in (0.013, 0.77, 1.01):
        fd = (w(t + 1e-7) - w(t - 1e-7)) / 2e-7
        assert np.allclose(w.rate(t), fd, rtol=1e-5, atol=1e-9)


def test_sampled_hold():
    h = fields.SampledHold([0.0, 0.1, 0.2], [[1, 0], [2, 0], [3, 0]])
    assert h(0.05)[0] == 1 and h(0.1)[0] == 2 and h(0.19)[0] == 2 and h(5)[0] == 3
    assert h.breakpoints(0.0, 0.2) == [0.1]
    with pytest.raises(ValueError, match="increasing"):
        fields.SampledHold([0.0, 0.0], [[1, 0], [2, 0]])


@pytest.mark.parametrize("bad", [dict(Bx=float("nan")), dict(frequency_hz=0.0),
                                 dict(frequency_hz=-1.0), dict(By="x")])
def test_waveform_validation(bad):
    with pytest.raises(ValueError, match=list(bad)[0]):
        fields.Oscillating(**bad)


def test_table1_preset_follows_the_paper():
    p = table1()
    assert p.n_segments == 11 and p.total_length == pytest.approx(110e-6)
    J = 1e-6 * (0.1e-6) ** 3 / 12
    assert np.allclose(p.kappa, 1e11 * J / 10e-6, rtol=1e-12, atol=0)                 # eq. 2
    assert p.magnetization[0] == 0.0                              # head not magnetic
    assert np.allclose(p.magnetization[1:], 8e5 * 0.1e-6 * 1e-6, rtol=1e-12, atol=0)  # M = Ms t w
    assert p.xi[0] == p.eta[0] == 0.05
    assert np.all(p.xi[1:] == 6.2e-3) and np.all(p.eta[1:] == 12.4e-3)


def test_multilayer_and_central_joint():
    ml = multilayer()
    ej = 1e-6 / 12 * (1e11 * 50e-9 ** 3 + 8 * 70e9 * ((25e-9 + 25e-9) ** 3 - (25e-9) ** 3))
    assert np.allclose(ml.kappa, ej / 10e-6, rtol=1e-12, atol=0)
    assert np.allclose(ml.magnetization[1:], 8e5 * 50e-9 * 1e-6, rtol=1e-12, atol=0)     # M = Ms t1 w
    assert np.allclose(multilayer(magnetization="table1").magnetization[1:], 8e5 * 0.1e-6 * 1e-6, rtol=1e-12, atol=0)
    cj = central_joint()
    soft = np.isclose(cj.kappa, _ej_core(TABLE1) / 10e-6, rtol=1e-9, atol=0)
    assert soft.tolist() == [False] * 5 + [True] + [False] * 4      # joint at 50 um
    assert np.allclose(cj.kappa[~soft], _ej_multilayer(TABLE1) / 10e-6, rtol=1e-12, atol=0)
    # refined: the 10 um gap spans two joints; the total compliance sum(1/kappa) = int ds/EJ stays
    cj20 = central_joint(n_tail=20)
    assert np.sum(1 / cj20.kappa) == pytest.approx(np.sum(1 / cj.kappa), rel=1e-12)


def test_two_link_preset():
    p = two_link()
    assert p.lengths.tolist() == [10e-6, 50e-6, 50e-6]
    assert math.isinf(p.kappa[0]) and math.isfinite(p.kappa[1])
    assert two_link(with_head=False).n_segments == 2


@pytest.mark.parametrize("field,value", [("lengths", [1e-6, -1e-6]), ("xi", [0.0, 1.0]),
                                         ("eta", [1.0]), ("magnetization", [np.nan, 0.0]),
                                         ("kappa", [])])
def test_invalid_params_name_the_field(field, value):
    good = dict(lengths=[1e-6, 1e-6], xi=[1.0, 1.0], eta=[1.0, 1.0],
                magnetization=[0.0, 1e-7], kappa=[1e-13])
    good[field] = value
    with pytest.raises(ValueError, match=field):
        SwimmerParams(**good)


def test_params_file_round_trip(tmp_path):
    p = two_link()
    path = tmp_path / "swimmer.json"
    path.write_text(json.dumps(p.to_dict()))
    q = load_params(path)
    assert np.array_equal(q.kappa, p.kappa) and np.array_equal(q.lengths, p.lengths)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="JSON"):
        load_params(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="unknown"):
        SwimmerParams.from_dict({**p.to_dict(), "colour": "red"})
    with pytest.raises(ValueError, match="preset"):
        preset("nope")
    with pytest.raises(ValueError, match="n_tail"):
        table1(0)


def test_vectorised_values_equal_the_scalar_ones():
    """Waveform.values(ts) (what the integrator calls once per step) is the
    same as value(t) at each time, for the vectorised and the default path."""
    ts = np.linspace(-0.3, 1.7, 23)
    for w in (fields.Oscillating(0.01, -0.02, 13.0, phase=0.4), fields.AbruptTurn(T_max=1.0)):
        assert np.array_equal(w.values(ts).shape, (ts.size, 2))
        assert np.allclose(w.values(ts), [w.value(t) for t in ts], rtol=1e-14, atol=1e-18)
