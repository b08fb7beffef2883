"""The integrator cores keep one contract (mml_sim.model.cores' docstring):
each advances to exactly t_end, reports every accepted step with its own
dense output as on_step(t0, t1, step), counts its steps, stops for a
deadline after a whole step and goes on from there as one call would, and
fails with SolverError when a call runs out of steps."""
import numpy as np
import pytest

from mml_sim import fields
from mml_sim.model import ChainModel
from mml_sim.model.cores import DenseCore, RosenbrockCore, make_core
from mml_sim.model.hydro import StokesletSwimmer
from mml_sim.model.params import table1
from mml_sim.model.radau import RadauCore
from mml_sim.model.stepping import SolverError

MODEL = ChainModel(table1())
FIELD = fields.Oscillating(0.01, 0.01, 8.0)      # smooth: one stretch
T_END = 0.05


def _dense_model():
    return StokesletSwimmer(table1(), points_per_segment=2, head_points=24)


CORES = {
    "radau-kernel": lambda: (MODEL, make_core(MODEL, "radau", 1e-6, 1e-9)),
    "radau-numpy": lambda: (MODEL, make_core(MODEL, "radau", 1e-6, 1e-9, kernel=False)),
    "ros34pw2": lambda: (MODEL, make_core(MODEL, "ros34pw2", 1e-6, 1e-9)),
    "dense": lambda: (_dense_model(), make_core(_dense_model(), None, 1e-4, 1e-9)),
}


def test_the_core_is_chosen_in_one_place():
    assert isinstance(make_core(MODEL), RadauCore)
    assert isinstance(make_core(MODEL, spatial=True), RadauCore)
    assert isinstance(make_core(MODEL, "ros34pw2", spatial=True), RosenbrockCore)
    assert isinstance(make_core(MODEL, "ros34pw2"), RosenbrockCore)
    assert isinstance(make_core(_dense_model()), DenseCore)
    for bad in ({"method": "euler"}, {"method": "radau", "spatial": True, "kernel": True},
                {"method": "ros34pw2", "fixed_step": 1e-3}, {"method": "ros34pw2", "kernel": True}):
        with pytest.raises(ValueError):
            make_core(MODEL, **bad)
    with pytest.raises(ValueError, match="dense"):
        make_core(_dense_model(), "ros34pw2")


@pytest.mark.parametrize("name", list(CORES))
def test_every_core_keeps_the_contract(name):
    model, core = CORES[name]()
    y0 = model.to_internal(model.straight_state())
    steps = []
    y, g = core.step_to(0.0, y0, T_END, FIELD, on_step=lambda a, b, s: steps.append((a, b, s)))
    # exactly to t_end, every step reported, back to back from t
    assert core.t_reached == T_END
    assert len(steps) == core.nsteps > 1
    assert steps[0][0] == 0.0 and steps[-1][1] == T_END
    assert all(steps[k][1] == steps[k + 1][0] for k in range(len(steps) - 1))
    # each step's dense output: states (len(tau), n), its ends the states
    prev = y0
    scale = np.abs(y0).max() + 1
    for a, b, step in steps:
        ends = step(np.array([0.0, 1.0]))
        assert ends.shape == (2, y0.size)
        assert np.abs(ends[0] - prev).max() < 1e-9 * scale
        mid = step(0.5)
        assert mid.shape == (1, y0.size) and np.all(np.isfinite(mid))
        prev = ends[1]
    assert np.abs(prev - y).max() < 1e-12 * scale
    # g: the velocity at the end (the field seen from the left there);
    # Radau IIA's is its last stage's, converged to the Newton tolerance
    want = model.fun_internal(np.nextafter(T_END, 0), y, FIELD) if model is not MODEL else \
        model.velocity_internal(y, np.asarray(FIELD(np.nextafter(T_END, 0))))
    tol = 1e-5 if name.startswith("radau") else 1e-9
    assert np.abs(g - want).max() < tol * np.abs(want).max()


@pytest.mark.parametrize("name", list(CORES))
def test_a_deadline_stops_after_a_step_and_going_on_is_one_call(name):
    model, one = CORES[name]()
    _, cut = CORES[name]()
    y0 = model.to_internal(model.straight_state())
    y_one, _ = one.step_to(0.0, y0, T_END, FIELD, jump=True)
    y, g = cut.step_to(0.0, y0, T_END, FIELD, jump=True, deadline=0.0)
    calls = 1
    assert 0.0 < cut.t_reached < T_END and cut.nsteps == 1
    while cut.t_reached < T_END:
        y, g = cut.step_to(cut.t_reached, y, T_END, FIELD, g=g, jump=False, deadline=0.0)
        calls += 1
    assert calls == one.nsteps == cut.nsteps
    assert np.array_equal(y, y_one)


@pytest.mark.parametrize("name", list(CORES))
def test_a_call_that_runs_out_of_steps_fails(name):
    model, core = CORES[name]()
    y0 = model.to_internal(model.straight_state())
    with pytest.raises(SolverError, match="stopped advancing"):
        core.step_to(0.0, y0, 1.0, FIELD, jump=True, max_steps=2)
