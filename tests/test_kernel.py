"""The compiled Newton iteration (mml_sim/model/_kernel.c) against its numpy
reference: same arithmetic to rounding, for every geometry the presets make,
in one iteration, in the error filter and over whole runs; bad buffers are
refused before anything is written."""

import numpy as np
import pytest

from mml_sim.fields import AbruptTurn, Oscillating
from mml_sim.model import ChainModel, integrate
from mml_sim.model import radau
from mml_sim.model.params import central_joint, table1, two_link
from mml_sim.model.radau import RadauCore

F8 = Oscillating(0.01, 0.01, 8.0)
GEOMETRIES = [table1(), table1(40), central_joint(), two_link()]
IDS = ["table1", "table1_N40", "central_joint", "two_link"]


def test_the_kernel_is_built_and_used_by_default():
    """setup builds it; the integrator takes it unless told not to."""
    assert radau._kernel is not None
    m = ChainModel(table1())
    assert RadauCore(m, 1e-6, 1e-8, np.inf, None).kernel
    assert not RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=False).kernel


def test_asking_for_a_missing_kernel_is_an_error(monkeypatch):
    monkeypatch.setattr(radau, "_kernel", None)
    m = ChainModel(table1())
    with pytest.raises(ValueError, match="kernel"):
        RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=True)
    assert not RadauCore(m, 1e-6, 1e-8, np.inf, None).kernel   # falls back


@pytest.mark.parametrize("field", [F8, AbruptTurn(0.01, 0.01, 8.0, T_max=0.4)],
                         ids=["oscillating", "abrupt_turn"])
def test_whole_runs_agree(field):
    """Same steps, same Newton iterations, same states to rounding."""
    m = ChainModel(table1())
    runs = []
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        y, _ = core.step_to(0.0, m.straight_state(), 0.4, field)
        runs.append((y, core.nsteps, core.nnewton, core.nrejected))
    (yc, *nc), (yn, *nn) = runs
    assert nc == nn
    assert np.abs(yc - yn).max() < 1e-9


def test_integrate_selects_the_iteration():
    m = ChainModel(table1())
    a = integrate(m, F8, (0, 0.2), rtol=1e-7)
    b = integrate(m, F8, (0, 0.2), rtol=1e-7, kernel=False)
    assert a.nsteps == b.nsteps
    assert np.abs(m.to_internal(a.y[-1]) - m.to_internal(b.y[-1])).max() < 1e-9
    with pytest.raises(ValueError, match="kernel"):
        integrate(m, F8, (0, 0.01), method="ros34pw2", kernel=True)


def _attempt_inputs(m, core, restart, h=4e-3, t=0.1, method="ros34pw2", prev_kernel=False):
    """What step_to hands an attempt: a state 0.1 s into the stroke, the
    field at the stage times and the midpoint, and (continuing) the
    polynomial of a step of 3 ms that ended there (made by ``method`` and
    a core with ``prev_kernel``)."""
    M = core.M
    y = m.to_internal(integrate(m, F8, (0, t), rtol=1e-8, method=method).y[-1])
    ts = t + M.c_mid * h
    ts[M.s - 1] = np.nextafter(t + h, -np.inf)
    Bs = F8.values(ts)
    if restart:
        return y, Bs, None, None
    h0 = 3e-3
    prev = RadauCore(m, 1e-9, 1e-11, np.inf, None, stages=M.s, kernel=prev_kernel)
    nodes = []
    prev.step_to(t - h0, m.to_internal(integrate(m, F8, (0, t - h0), rtol=1e-8,
                                                 method=method).y[-1]), t, F8,
                 on_step=lambda t0, t1, d: nodes.append((t0, t1, d)))
    t0, t1, dense = nodes[-1]
    core._prev = (t0, t1, t1 - t0, dense)
    return dense.nodes[-1], Bs, dense, m.velocity_internal(dense.nodes[-1], F8(t))


@pytest.mark.parametrize("params", GEOMETRIES, ids=IDS)
@pytest.mark.parametrize("s", [3, 5])
@pytest.mark.parametrize("restart", [True, False], ids=["restart", "continuing"])
def test_one_whole_attempt_matches_numpy(params, s, restart):
    """The compiled attempt (prediction, Newton matrix and its shape
    derivative, the banded factorisations, simplified Newton, the error
    estimate) against the numpy path it replaces: the same iterations, the
    same stages, error and velocity to rounding."""
    m = ChainModel(params)
    out = {}
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, stages=s, kernel=kernel)
        y, Bs, poly, g = _attempt_inputs(m, core, restart)
        ok, K, nodes, en, g0 = core._attempt(0.1, y, 4e-3, Bs, poly, g, F8)
        out[kernel] = ok, K, nodes, en, g0, core._nit, core._eta
    (okc, Kc, Nc, enc, gc, itc, etac), (okn, Kn, Nn, enn, gn, itn, etan) = out[True], out[False]
    assert okc and okn and itc == itn >= 2
    assert np.abs(Nc - Nn).max() <= 1e-11 * np.abs(Nn).max()
    assert np.abs(Kc - Kn).max() <= 1e-8 * np.abs(Kn).max()
    assert np.abs(gc - gn).max() <= 1e-9 * np.abs(gn).max()
    # (the estimate and the rate are differences of nearly equal numbers:
    # rounding shows in their 6th digit)
    assert enc == pytest.approx(enn, rel=1e-4) and enn > 0   # (> 1 at s = 3: the second estimate)
    assert etac == pytest.approx(etan, rel=1e-4)


def test_a_failed_attempt_is_reported_as_numpy_reports_it():
    """A step far too long for the Newton iteration: both paths give up
    after the same number of iterations; the core then halves the step."""
    m = ChainModel(table1())
    res = []
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        y, Bs, poly, g = _attempt_inputs(m, core, True, h=0.1)
        ok, *_ = core._attempt(0.1, y, 0.1, Bs, poly, g, F8)
        res.append((ok, core._nit))
    assert res[0] == res[1] and res[0][0] is False


def test_bad_step_buffers_are_refused():
    m = ChainModel(table1())
    core = RadauCore(m, 1e-6, 1e-8, np.inf, None)
    y, Bs, _, _ = _attempt_inputs(m, core, True)
    s, ns = core.M.s, m.n_state
    Bst = np.ascontiguousarray(Bs[:, 0] + 1j * Bs[:, 1])

    def call(**kw):
        a = dict(ictx=core._ictx, ctx=core._ctx, sint=core._sint, sdbl=core._sdbl, y=y,
                 h=4e-3, Bs=Bst, B0=complex(*F8(0.1)), prev=np.empty(0), ratio=1.0, g=np.empty(ns),
                 flags=6, eta=1.0, max_newton=7, K=np.empty((s, ns)), Q=np.empty((s, ns)),
                 spc=np.empty(0), dlt=np.empty(0), frc=np.empty(0))
        a.update(kw)
        return radau._kernel.radau_attempt(*a.values())

    assert call()[0] == 0
    bad_sint = core._sint.copy()
    bad_sint[2] = 10 ** 6                   # a storage position outside the matrix
    bad_ictx = core._ictx.copy()
    bad_ictx[7] = 10 ** 6                   # a torque row outside the system
    K, Q, g = np.full((s, ns), 7.0), np.full((s, ns), 7.0), np.full(ns, 7.0)
    for kw in ({"y": y[:-1]}, {"Bs": Bst[:-1]}, {"sdbl": core._sdbl[:-1]},
               {"sint": bad_sint}, {"ictx": bad_ictx}, {"ctx": core._ctx[:-1]},
               {"K": np.empty((s - 1, ns))}, {"h": -1.0}, {"max_newton": 0},
               {"flags": 4}):                # continuing without the polynomial
        with pytest.raises(ValueError):
            call(**{"K": K, "Q": Q, "g": g, **kw})
    # refused before anything is written
    assert np.all(K == 7.0) and np.all(Q == 7.0) and np.all(g == 7.0)
    Kr = np.empty((s, ns))
    Kr.flags.writeable = False
    with pytest.raises(TypeError, match="read-write"):
        call(K=Kr)


# ------------------------------------------------- the side wall and the loads
# (forces.SideWall's drag and forces.HeadForce / UniformFlow on the compiled
# step: the kernel's twin of each, read_drag in _kernel.c)

def _wall(p, y=-40e-6):
    from mml_sim.model.forces import SideWall
    return SideWall(p, wall_y_m=y)


def _models():
    from mml_sim.model.forces import HeadForce, UniformFlow
    p, c, two = table1(), central_joint(), two_link()
    return {
        "wall_table1": ChainModel(p, drag=_wall(p)),
        # a wall below a chain of multi-segment rigid bodies (offsets in a body)
        "wall_two_link": ChainModel(two, drag=_wall(two, -30e-6)),
        "wall_central_joint": ChainModel(c, drag=_wall(c, -45e-6)),
        "flow_head_force": ChainModel(p, forcing=[UniformFlow([1.5e-6, -1e-6]),
                                                  HeadForce([1e-12, -2e-12])]),
        "wall_flow": ChainModel(p, drag=_wall(p, 45e-6 * -1),
                                forcing=[UniformFlow([0.5e-6, 2e-6])]),
    }


MODELS = list(_models())


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("restart", [True, False], ids=["restart", "continuing"])
def test_a_walled_or_loaded_attempt_matches_numpy(name, restart):
    """The compiled attempt with a drag that depends on position and with
    further loads, against the numpy attempt (ChainModel.drag_at,
    ChainModel.applied): the same iterations, stages to rounding."""
    m = _models()[name]
    assert m.kernel_ok
    out = {}
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        assert core.kernel is kernel
        # (the inputs from the compiled path: the same for both)
        y, Bs, poly, g = _attempt_inputs(m, core, restart, method=None, prev_kernel=None)
        ok, K, nodes, en, g0 = core._attempt(0.1, y, 4e-3, Bs, poly, g, F8)
        out[kernel] = ok, K, nodes, en, g0, core._nit
    (okc, Kc, Nc, enc, gc, itc), (okn, Kn, Nn, enn, gn, itn) = out[True], out[False]
    assert okc and okn and itc == itn >= 2
    assert np.abs(Nc - Nn).max() <= 1e-11 * np.abs(Nn).max()
    assert np.abs(Kc - Kn).max() <= 1e-8 * np.abs(Kn).max()
    assert np.abs(gc - gn).max() <= 1e-9 * np.abs(gn).max()
    assert enc == pytest.approx(enn, rel=1e-4) and enn > 0


@pytest.mark.parametrize("gap", [1.1, 1.3, 2.0, 6.0, 200.0])
def test_the_walled_velocity_matches_numpy_near_and_far(gap):
    """The velocity of a straight swimmer across the wall (the Newton-Euler
    solve at the step's start) with its head's centre ``gap`` radii from it
    -- the lubrication form, the join, Faxen's and Brenner's series and
    the tail's table all in use -- and tilted, so that every point has its
    own distance: compiled against numpy to rounding."""
    p = table1()
    a = p.lengths[0] / 2
    m = ChainModel(p, drag=_wall(p, 0.0))
    # the head's free end on the wall's normal, the body pointing away from it
    y = m.to_internal(m.straight_state(0.0, gap * a, 1.2))
    y[3:] += 0.05 * np.sin(np.arange(m.n_state - 3))        # a bent tail
    out = []
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        y0, Bs, poly, g = y, F8.values(0.1 + 1e-5 * core.M.c_mid), None, None
        out.append(core._attempt(0.1, y0, 1e-5, Bs, poly, g, F8)[4])
    gc, gn = out
    assert np.abs(gc - gn).max() <= 1e-12 * np.abs(gn).max()


@pytest.mark.parametrize("name", MODELS)
def test_walled_and_loaded_runs_agree(name):
    """Whole runs: with a fixed step both paths take the same steps and
    end within 1e-12 of the stroke (relative); adaptive, both are within
    their own accuracy of a tight reference (the error estimate's rounding
    may flip a step decision, not the result)."""
    m = _models()[name]
    a = integrate(m, F8, (0, 0.25), fixed_step=2.5e-3, kernel=True)
    b = integrate(m, F8, (0, 0.25), fixed_step=2.5e-3, kernel=False)
    assert np.abs(m.to_internal(a.y[-1]) - m.to_internal(b.y[-1])).max() < 1e-12
    ref = integrate(m, F8, (0, 0.25), rtol=1e-10, atol=1e-13)
    swum = np.abs(ref.y[-1, :2] - ref.y[0, :2]).max()
    for kernel in (True, False):
        c = integrate(m, F8, (0, 0.25), rtol=1e-6, atol=1e-9, kernel=kernel)
        assert np.abs(c.y[-1, :2] - ref.y[-1, :2]).max() < 1e-5 * swum


def test_running_into_the_wall_is_the_same_error_on_both_paths():
    """A wall the stroke reaches: the compiled step raises the drag law's
    own error, as the numpy attempt does, and at the same time."""
    from mml_sim.model.forces import SideWall
    p = table1()
    m = ChainModel(p, drag=_wall(p, -20e-6))
    seen = []
    for kernel in (True, False):
        core = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=kernel)
        steps = []
        with pytest.raises(ValueError, match="touches the wall") as exc:
            core.step_to(0.0, m.to_internal(m.straight_state()), 0.5, F8,
                         on_step=lambda t0, t1, d: steps.append(t1))
        assert str(exc.value) == SideWall.TOUCHING
        seen.append(steps)
    assert seen[0] and len(seen[0]) == len(seen[1])
    assert seen[0][-1] == pytest.approx(seen[1][-1], rel=1e-9)


def test_a_law_without_a_compiled_form_runs_on_numpy():
    """A drag that depends on position but offers no kernel table (a law
    written outside the project), or a forcing term without one: numpy,
    and asking for the kernel is an error."""
    from mml_sim.model.forces import Forcing, SideWall
    p = table1()

    class Mine(SideWall):
        def kernel_table(self, model):
            return None

    class Pull(Forcing):
        def generalised(self, model, Y):
            return np.zeros(np.shape(Y))

    for m in (ChainModel(p, drag=Mine(p, wall_y_m=-40e-6)), ChainModel(p, forcing=[Pull()])):
        assert not m.kernel_ok
        assert not RadauCore(m, 1e-6, 1e-8, np.inf, None).kernel
        with pytest.raises(ValueError, match="kernel"):
            RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=True)


def test_bad_wall_and_load_tables_are_refused():
    m = _models()["wall_flow"]
    core = RadauCore(m, 1e-6, 1e-8, np.inf, None)
    y, Bs, _, _ = _attempt_inputs(m, core, True, method=None)
    s, ns = core.M.s, m.n_state

    def call(dlt=m.kernel_drag, frc=m.kernel_loads):
        return radau._kernel.radau_attempt(
            core._ictx, core._ctx, core._sint, core._sdbl, y, 4e-3,
            np.ascontiguousarray(Bs), complex(*F8(0.1)), np.empty(0), 1.0, np.empty(ns), 6,
            1.0, 7, np.empty((s, ns)), np.empty((s, ns)), np.empty(0), dlt, frc)

    assert call()[0] == 0
    bad_body = m.kernel_drag.copy()
    bad_body[-6] = m.n_bodies                     # the last segment's body
    bad_side = m.kernel_drag.copy()
    bad_side[3] = 0.5
    bad_table = m.kernel_drag.copy()
    bad_table[17] = bad_table[16]                 # table nodes not increasing
    for kw in ({"dlt": m.kernel_drag[:-1]}, {"dlt": bad_body}, {"dlt": bad_side},
               {"dlt": bad_table}, {"frc": m.kernel_loads[:-1]}):
        with pytest.raises(ValueError, match="dlt|frc"):
            call(**kw)
