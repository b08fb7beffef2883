"""The integrators' scipy-like conventions (issue 14, item 1): per-component
atol in SI units, a result with status / message / success and counters,
and bounds on the cost (as scipy's test_ivp bounds nfev)."""

import numpy as np
import pytest

from mml_sim import fields
from mml_sim.model import ChainModel
from mml_sim.model.integrate import integrate
from mml_sim.model.params import table1

M = ChainModel(table1())
W8 = fields.Oscillating(0.01, 0.01, 8.0)


@pytest.mark.parametrize("method", ["radau", "ros34pw2"])
def test_si_atol_per_component(method):
    """1e-11 m on the positions (1e-6 of the 10 um segment) and 1e-6 rad on
    the angles is the internal scalar 1e-6: the same steps, the same path."""
    a = integrate(M, W8, (0, 0.5), rtol=1e-4, atol=1e-6, method=method)
    si = np.r_[1e-11, 1e-11, np.full(M.n_state - 2, 1e-6)]
    b = integrate(M, W8, (0, 0.5), rtol=1e-4, atol=si, method=method)
    assert a.nsteps == b.nsteps and np.array_equal(a.y, b.y)
    # each component on its own: loose on the angles only (0.05 rad), the
    # position scale unchanged -> fewer steps and a worse shape
    loose = integrate(M, W8, (0, 0.5), rtol=1e-4, atol=np.r_[si[:2], np.full(M.n_state - 2, 5e-2)],
                      method=method)
    ref = integrate(M, W8, (0, 0.5), rtol=1e-10, atol=1e-12, method=method)
    assert loose.nsteps < a.nsteps
    assert np.abs(loose.y[-1, 2:] - ref.y[-1, 2:]).max() > np.abs(a.y[-1, 2:] - ref.y[-1, 2:]).max()


def test_bad_atol_is_refused():
    with pytest.raises(ValueError, match="atol"):
        integrate(M, W8, (0, 0.1), atol=np.ones(3) * 1e-9)
    with pytest.raises(ValueError, match="atol"):
        integrate(M, W8, (0, 0.1), atol=-1.0)
    with pytest.raises(ValueError, match="atol"):
        integrate(M, W8, (0, 0.1), atol=np.r_[1e-9, np.nan, np.ones(M.n_state - 2)])


def test_result_reports_like_solve_ivp():
    s = integrate(M, W8, (0, 0.25), rtol=1e-4)
    assert s.status == 0 and s.success and "reached the end" in s.message
    assert s.nsteps > 0 and s.nfev >= s.nsteps and s.nlu > 0


@pytest.mark.parametrize("method,max_steps,max_nfev", [("radau", 100, 110),
                                                      ("ros34pw2", 300, 1500)])
def test_cost_is_bounded(method, max_steps, max_nfev):
    """One simulated second of Table 1 at 8 Hz, rtol 1e-4: Radau IIA takes
    ~10 steps per period (82 measured), ROS34PW2 ~31 (251); the bounds catch
    a regression of the step-size control (counts, not timings)."""
    s = integrate(M, W8, (0, 1.0), rtol=1e-4, atol=1e-6, method=method)
    assert s.nsteps <= max_steps and s.nfev <= max_nfev, (s.nsteps, s.nfev)
