"""Several swimmers under one field (issue 14, item 5, offline): independent
under RFT, and selectively steered by their different frequency responses."""

import numpy as np
import pytest

from mml_sim import fields
from mml_sim.model import ChainModel
from mml_sim.model.integrate import integrate
from mml_sim.model.many import TwoFrequencyField, selective, simulate
from mml_sim.model.params import multilayer, table1


def test_each_swimmer_follows_the_shared_field_alone():
    """Under RFT there is no coupling: together or alone, the same path."""
    w = fields.Oscillating(0.01, 0.01, 8.0)
    a, b = ChainModel(table1()), ChainModel(multilayer())
    y0b = b.straight_state(0.0, 50e-6, 0.3)
    both = simulate([a, b], w, (0.0, 0.5), [None, y0b])
    alone = integrate(b, w, (0.0, 0.5), y0b)
    assert np.array_equal(both[1].y, alone.y)
    with pytest.raises(ValueError):
        simulate([a, b], w, (0.0, 0.5), [None])


def test_two_frequency_field_switches_at_zeros_with_the_axis_reversed():
    f = TwoFrequencyField(50.0, 5, 8.0, 2)
    assert f.period == pytest.approx(0.1 + 0.25)
    assert np.allclose(f(0.05), [0.01, 0.01 * np.sin(2 * np.pi * 50 * 0.05)])
    assert f(0.1 + 1e-9)[0] == -0.01 and abs(f(0.1 + 1e-9)[1]) < 1e-8
    assert f.breakpoints(0.0, 0.75) == pytest.approx([0.1, 0.35, 0.45, 0.7])


def test_one_field_moves_one_swimmer_and_not_the_other():
    """50 periods at 50 Hz along +x, then n2 periods at 8 Hz along -x: with
    n2 chosen for the multilayer, it stays (its net drift < 10 % of Table
    1's) while Table 1 travels: the two designs' different frequency
    responses let one global field steer them apart."""
    r = selective(ChainModel(table1()), ChainModel(multilayer()), 50.0, 8.0, n1=50)
    assert abs(r["stayer_drift_m_per_cycle"]) < 0.1 * abs(r["mover_drift_m_per_cycle"])
    assert r["mover_drift_m_per_cycle"] > 2e-6


def test_cycle_stats_of_several_swimmers_under_rft_are_each_alone():
    """cycle_stats_many without coupling is each swimmer's own cycle_stats,
    number for number; the periods default to the slowest swimmer's."""
    from mml_sim.model.analysis import cycle_stats
    from mml_sim.model.many import cycle_stats_many
    w = fields.Oscillating(0.01, 0.01, 20.0)
    a, b = ChainModel(table1()), ChainModel(multilayer())
    both = cycle_stats_many([a, b], w, 6, 2)
    assert both[0] == cycle_stats(a, w, 6, 2, rtol=1e-7, atol=1e-9)
    assert both[1] == cycle_stats(b, w, 6, 2, rtol=1e-7, atol=1e-9)
    assert both[0].steady > 2 * both[1].steady       # different frequency responses
