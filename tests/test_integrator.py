"""The integrator: order, error control, tick-by-tick stepping and restarts."""

import numpy as np
import pytest

from mml_sim.fields import Oscillating, SampledHold
from mml_sim.model import ChainModel, SolverError, Stepper, integrate
from mml_sim.model.analysis import cycle_stats, run_periods
from mml_sim.model.params import table1

F8 = Oscillating(0.01, 0.01, 8.0)


def test_ros34pw2_is_third_order_on_the_swimmer():
    """Fixed steps (error control off): halving h divides the error of the
    state after one period by ~8 (third order; we require > 6)."""
    m = ChainModel(table1())
    y0 = run_periods(m, F8, 1, 0, rtol=1e-10).y[-1]
    T = F8.period

    def run(n, rtol=0.9):
        return integrate(m, F8, (T, 2 * T), y0, rtol=rtol, atol=1.0, max_step=T / n,
                         method="ros34pw2").y[-1]

    ref = integrate(m, F8, (T, 2 * T), y0, rtol=1e-11, atol=1e-13, method="ros34pw2").y[-1]
    errs = [np.abs(run(n) - ref)[2:].max() for n in (200, 400, 800)]
    assert errs[0] / errs[1] > 6 and errs[1] / errs[2] > 6


def test_tolerance_controls_the_error():
    m = ChainModel(table1())
    ref = cycle_stats(m, F8, rtol=1e-11, atol=1e-13).steady
    loose = cycle_stats(m, F8, rtol=1e-6, atol=1e-9).steady
    tight = cycle_stats(m, F8, rtol=1e-9, atol=1e-11).steady
    assert abs(tight - ref) < abs(loose - ref)
    assert abs(tight - ref) < 1e-4 * abs(ref)


def test_stepper_with_sampled_field_matches_offline():
    """A node's view: the eq. 11 field sampled at 500 Hz, held between
    samples, advanced in 1 ms ticks.  Matches integrate() on the same held
    field to 1e-6 of the body length, and the continuous field's displacement
    per cycle within 3%."""
    m = ChainModel(table1())
    T = F8.period
    held = SampledHold.sample(F8, 0.0, 10 * T, 500.0)
    st = Stepper(m, rtol=1e-8, atol=1e-10)
    xs = [0.0]
    for k in range(1, 1251):          # 1 ms ticks on an integer clock, 10 periods
        st.advance_to(k * 1e-3, held((k - 1) * 1e-3))
        if k % 125 == 0:
            xs.append(st.y[0])
    off = integrate(m, held, (0, 10 * T), rtol=1e-8, atol=1e-10).y[-1]
    assert np.abs(st.y[:2] - off[:2]).max() < 1e-6 * m.params.total_length
    d_node = (xs[10] - xs[6]) / 4
    d_cont = cycle_stats(m, F8).steady
    assert d_node == pytest.approx(d_cont, rel=0.03)


def test_stepper_result_does_not_depend_on_tick():
    m = ChainModel(table1())
    B = np.array([0.01, 0.004])
    a, b = Stepper(m, rtol=1e-9), Stepper(m, rtol=1e-9)
    for _ in range(50):
        a.advance(2e-3, B)
    for _ in range(200):
        b.advance(5e-4, B)
    assert np.allclose(a.y[:2], b.y[:2], rtol=0, atol=1e-7 * m.params.total_length)
    assert np.allclose(a.y[2:], b.y[2:], rtol=0, atol=1e-7)


def test_bad_arguments_raise_clear_errors():
    m = ChainModel(table1())
    with pytest.raises(ValueError, match="t_span"):
        integrate(m, F8, (1.0, 0.0))
    with pytest.raises(ValueError, match="y0"):
        integrate(m, F8, (0, 1), np.zeros(3))
    with pytest.raises(ValueError, match="rtol"):
        integrate(m, F8, (0, 1), rtol=-1)
    st = Stepper(m)
    y = st.y
    with pytest.raises(ValueError, match="B"):
        st.advance(1e-3, [np.nan, 0.0])
    with pytest.raises(ValueError, match="dt"):
        st.advance(-1.0, [0.0, 0.0])
    assert np.array_equal(st.y, y) and st.t == 0.0


def test_step_size_underflow_is_reported():
    m = ChainModel(table1())
    # a field that turns NaN makes the problem unsolvable: the solver must say so
    with pytest.raises(SolverError):
        integrate(m, lambda t: (np.nan, 0.0) if t > 1e-4 else (0.01, 0.0), (0, 1e-3))
