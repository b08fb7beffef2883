"""How the swimmer is measured (issue 14, item 6): the start-up transient
from the slowest relaxation time, so drift values are settled at every
frequency, and the sideways drift is not an artefact at 1 kHz."""

import math

import pytest

from mml_sim.fields import Oscillating
from mml_sim.model import ChainModel
from mml_sim.model.analysis import cycle_stats, default_periods, relaxation_time
from mml_sim.model.params import multilayer, table1

T1 = ChainModel(table1())


def test_periods_follow_the_relaxation_time():
    tau = relaxation_time(T1, 0.01)
    assert tau == pytest.approx(26.7e-3, rel=3e-3)
    assert default_periods(8.0, tau) == (3 + 4, 4)            # 10 tau = 2.1 periods -> 3
    assert default_periods(70.0, tau) == (19 + 5, 5)
    assert default_periods(0.5, tau) == (2 + 4, 4)            # never under 2 periods
    tau_ml = relaxation_time(ChainModel(multilayer()), 0.01)
    assert tau_ml == pytest.approx(53.3e-3, rel=3e-3)
    assert default_periods(500.0, tau_ml)[0] == math.ceil(10 * tau_ml * 500) + 5
    with pytest.raises(ValueError):
        default_periods(8.0, math.inf)


@pytest.mark.parametrize("f", [8.0, 70.0, 300.0])
def test_default_drift_is_settled(f):
    """The default measurement equals one after 40 relaxation times of
    transient to 2e-5 (the old fixed 30 periods were off by 2.4e-4 at 70 Hz
    and 3e-3 at 200-500 Hz)."""
    w = Oscillating(0.01, 0.01, f)
    d = cycle_stats(T1, w, rtol=1e-9, atol=1e-11).steady
    n_long = math.ceil(40 * 26.7e-3 * f) + 5
    ref = cycle_stats(T1, w, n_long, 5, rtol=1e-9, atol=1e-11).steady
    assert d == pytest.approx(ref, rel=2e-5)


def test_no_sideways_drift_at_1_khz():
    """By the symmetry of eq. 11 the steady drift is along x; settled, the
    sideways part is below 1e-3 of it (it was spurious before)."""
    cs = cycle_stats(T1, Oscillating(0.01, 0.01, 1000.0), rtol=1e-8, atol=1e-10)
    assert abs(cs.steady_y) < 1e-3 * abs(cs.steady)
