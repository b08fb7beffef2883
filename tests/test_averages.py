"""The averages over the stroke (mml_sim.model.averages): each removes a
sinusoidal stroke from a drifting path exactly, and the block, sliding,
trailing and windowed means agree with each other where their windows do."""
import numpy as np
import pytest

from mml_sim.model.averages import (block_means, period_means, sliding_means, trailing_mean,
                                    uniform_window_means)

P = 0.125
V = 3e-6           # drift, m/s
A = 1e-5           # stroke amplitude, m


def _path(t):
    return np.stack([V * t + A * np.sin(2 * np.pi * t / P), A * np.cos(2 * np.pi * t / P)], 1)


def test_the_sliding_mean_removes_the_stroke_exactly():
    t = np.arange(0, 2, 0.01)                    # 12.5 samples a period: not a multiple
    ta, pa = sliding_means(t, _path(t), P)
    # the mean of a line over [t - P, t] is its value at t - P/2; the
    # stroke's trapezoid residue at 10 ms steps is below 2 nm
    assert np.allclose(pa[:, 0], V * (ta - P / 2), rtol=0, atol=2e-9)
    assert np.abs(pa[:, 1]).max() < 2e-9
    assert ta[0] >= P and len(ta) == np.sum(t >= P)


def test_block_and_period_means_agree_on_uniform_samples():
    t = np.arange(0, 2 + 1e-12, P / 16)
    xy = _path(t)
    tb, b = block_means(t, xy, P)
    tp, p = period_means(t, xy, P)
    assert len(b) == len(p) == 16
    # the rectangle rule is exact on the periodic part; both see the drift
    # at their block's centre (the block mean's centre is half a step early)
    assert np.allclose(b[:, 0], V * tb, atol=1e-15) and np.abs(b[:, 1]).max() < 1e-15
    assert np.allclose(p[:, 0], V * tp, atol=5e-10) and np.abs(p[:, 1]).max() < 5e-10
    assert np.allclose(tp, tb + P / 32)


def test_trailing_is_the_newest_sliding_mean_and_the_windows_are_its_samples():
    t = np.linspace(0, 1, 161)                   # uniform, 20 steps a period
    xy = _path(t)
    ta, pa = sliding_means(t, xy, P)
    assert np.allclose(trailing_mean(t, xy, P), pa[-1], rtol=0, atol=1e-18)
    ends = np.arange(20, 161, 7)
    w = uniform_window_means(xy, ends, 20)
    assert np.allclose(w, pa[np.searchsorted(ta, t[ends])], rtol=0, atol=1e-18)
    # while the history is shorter than the window: the mean of what there is
    short = trailing_mean(t[:5], xy[:5], P)
    assert np.allclose(short, sliding_means(t[:5], xy[:5], t[4])[1][-1], atol=1e-18)
    # (K, 2, 2): the tracker averages head and pivot together
    both = trailing_mean(t, np.stack([xy, 2 * xy], 1), P)
    assert both.shape == (2, 2) and np.allclose(both[1], 2 * both[0], atol=1e-18)
    assert trailing_mean([], np.zeros((0, 2)), P) is None
    assert trailing_mean([0.3], xy[:1], P) == pytest.approx(xy[0])
