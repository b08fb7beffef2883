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


def _step_inputs(m, s=5, h=2e-3):
    """A restart as RadauCore.step_to makes it, from a state on the way
    (0.1 s into the 8 Hz stroke): constant stage guesses (the velocity
    there), the stage fields and the factored Newton matrix."""
    y = m.to_internal(integrate(m, F8, (0, 0.1), rtol=1e-6, method="ros34pw2").y[-1])
    M = radau.radau_iia(s)
    g, A0, C0 = m.newton_setup(y, F8(0.1))
    K = np.tile(g, (s, 1))
    hA = h * M.A
    Q = y + hA @ K
    Bs = F8.values(0.1 + h * M.c)
    Bc = (Bs[:, 0] + 1j * Bs[:, 1])[:, None]
    fac = m.factor_shifted(A0, C0, h * M.shifts)
    return y, Q, K, hA, Bc, fac


@pytest.mark.parametrize("params", GEOMETRIES, ids=IDS)
@pytest.mark.parametrize("s", [3, 5])
def test_one_iteration_matches_numpy(params, s):
    m = ChainModel(params)
    cc = RadauCore(m, 1e-6, 1e-8, np.inf, None, stages=s)
    cn = RadauCore(m, 1e-6, 1e-8, np.inf, None, stages=s, kernel=False)
    _, Q, K, hA, Bc, fac = _step_inputs(m, s)
    Qc, Kc, Qn, Kn = Q.copy(), K.copy(), Q.copy(), K.copy()
    steps = []
    for _ in range(3):                     # three iterations in a row
        dc = cc._iterate(Qc, Kc, hA, Bc, fac)
        dn = cn._iterate(Qn, Kn, hA, Bc, fac)
        assert dc == pytest.approx(dn, rel=1e-9)
        assert dn > 0
        steps.append(dn)
    assert steps[-1] < steps[0]            # a converging iteration
    assert np.abs(Kc - Kn).max() <= 1e-10 * np.abs(Kn).max()
    assert np.abs(Qc - Qn).max() <= 1e-12 * np.abs(Qn).max()
    assert not np.allclose(Qc, Q)          # it did move


@pytest.mark.parametrize("params", GEOMETRIES, ids=IDS)
def test_error_filter_matches_numpy(params):
    m = ChainModel(params)
    cc = RadauCore(m, 1e-6, 1e-8, np.inf, None)
    cn = RadauCore(m, 1e-6, 1e-8, np.inf, None, kernel=False)
    y, _, K, _, _, fac = _step_inputs(m)
    v = K[0] * np.linspace(0.5, 1.5, m.n_state)
    fc, fn = cc._filter(fac, y, v), cn._filter(fac, y, v)
    assert np.abs(fc - fn).max() <= 1e-11 * np.abs(fn).max()
    assert np.abs(fn).max() > 0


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


def test_bad_buffers_are_refused_and_nothing_is_written():
    m = ChainModel(table1())
    core = RadauCore(m, 1e-6, 1e-8, np.inf, None)
    _, Q, K, hA, Bc, fac = _step_inputs(m)
    lu, piv, _ = fac
    args = [core._ictx, core._ctx, Q, K, Bc, hA, lu.T, piv]
    Q0, K0 = Q.copy(), K.copy()
    bad = {
        3: K[:-1].copy(),                  # one stage short
        4: Bc[:-1].copy(),
        5: hA[:, :-1].copy(),
        7: piv[:-1].copy(),
        1: core._ctx[:-1].copy(),
    }
    for i, b in bad.items():
        a = list(args)
        a[i] = b
        with pytest.raises(ValueError):
            radau._kernel.newton_iteration(*a)
    bad_piv = piv.copy()
    bad_piv[0] = piv.size + 5              # a pivot outside the matrix
    with pytest.raises(ValueError, match="piv"):
        radau._kernel.newton_iteration(*args[:7], bad_piv)
    with pytest.raises(TypeError, match="read-write"):   # Q and K are written
        Qr = Q.copy()
        Qr.flags.writeable = False
        radau._kernel.newton_iteration(*args[:2], Qr, *args[3:])
    assert np.array_equal(Q, Q0) and np.array_equal(K, K0)


def test_integrate_selects_the_iteration():
    m = ChainModel(table1())
    a = integrate(m, F8, (0, 0.2), rtol=1e-7)
    b = integrate(m, F8, (0, 0.2), rtol=1e-7, kernel=False)
    assert a.nsteps == b.nsteps
    assert np.abs(m.to_internal(a.y[-1]) - m.to_internal(b.y[-1])).max() < 1e-9
    with pytest.raises(ValueError, match="kernel"):
        integrate(m, F8, (0, 0.01), method="ros34pw2", kernel=True)
