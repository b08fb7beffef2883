"""The tracking figures (mml_field_controller.tracking), on paths whose
answers are known, and on the closed loop as it steers today."""

import numpy as np
import pytest

from mml_field_controller.tracking import distance_to_polyline, measure

P = 0.125                                   # one field period at 8 Hz


def path_through(points, speed, rate=100.0, wobble=10e-6):
    """A head path along the polyline at ``speed`` (m/s), sampled at
    ``rate``, with a +-wobble oscillation across it at the field period
    (which the cycle average removes exactly), then resting at the end."""
    pts = np.asarray(points, dtype=float)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s_end = seg.sum()
    t = np.arange(0.0, s_end / speed + 3.0, 1.0 / rate)
    s = np.minimum(t * speed, s_end)
    xy = np.empty((len(t), 2))
    cum = np.r_[0.0, np.cumsum(seg)]
    for i, si in enumerate(s):
        k = min(np.searchsorted(cum, si, side="right") - 1, len(seg) - 1)
        u = (pts[k + 1] - pts[k]) / seg[k]
        n = np.array([-u[1], u[0]])
        moving = si < s_end
        xy[i] = pts[k] + u * (si - cum[k]) + n * wobble * np.sin(2 * np.pi * t[i] / P) * moving
    return t, xy


def test_a_path_on_the_polyline_has_no_cross_track_error_and_arrives_in_order():
    w = np.array([[100e-6, 0.0], [100e-6, 100e-6], [0.0, 100e-6]])
    t, xy = path_through([[0.0, 0.0], *w], speed=8e-6)
    tr = measure(t, xy, w, period=P, tolerance_m=5e-6)
    assert tr.reached_in_order
    # (only the periods that span a corner keep a part of the wobble)
    assert tr.cross_track_rms_m < 0.5e-6 and tr.cross_track_max_m < 4e-6
    # each 100 um leg at 8 um/s, arrival 5 um early, the average lagging P/2
    assert tr.leg_times_s[1] == pytest.approx(100 / 8, abs=0.05)
    assert tr.final_error_m < 1e-9 and tr.final_drift_m < 1e-12
    assert all(o < 4e-6 for o in tr.corner_overshoot_m)


def test_an_offset_path_gives_its_offset():
    w = np.array([[100e-6, 0.0]])
    t = np.arange(0, 20, 0.01)
    xy = np.stack([np.minimum(t * 6e-6, 100e-6), np.full_like(t, 3e-6)], 1)
    tr = measure(t, xy, w, period=P, tolerance_m=5e-6)
    # the polyline starts where the averaged head first is (y = 3 um), so
    # measure against a fixed start instead
    d = distance_to_polyline(xy, np.array([[0.0, 0.0], [100e-6, 0.0]]))
    assert np.allclose(d, 3e-6)
    assert tr.reached_in_order and tr.final_error_m == pytest.approx(3e-6, rel=1e-6)


def test_passing_the_last_waypoint_first_does_not_count():
    """The old demo check took the closest approach in any order: a last
    waypoint at the start counted as reached at once."""
    w = np.array([[100e-6, 0.0], [100e-6, 50e-6], [0.0, 0.0]])
    t, xy = path_through([[0.0, 0.0], [100e-6, 0.0]], speed=8e-6)     # never goes further
    tr = measure(t, xy, w, period=P, tolerance_m=5e-6)
    assert not tr.reached_in_order
    assert tr.arrivals_s[0] is not None and tr.arrivals_s[1] is None and tr.arrivals_s[2] is None


def test_corner_overshoot_is_how_far_past_the_corner_it_went():
    w = np.array([[100e-6, 0.0], [100e-6, 100e-6]])
    t, xy = path_through([[0.0, 0.0], [112e-6, 0.0], [112e-6, 12e-6], [100e-6, 12e-6],
                          [100e-6, 100e-6]], speed=8e-6, wobble=0.0)
    tr = measure(t, xy, w, period=P, tolerance_m=5e-6)
    assert tr.reached_in_order
    assert tr.corner_overshoot_m[0] == pytest.approx(12e-6, abs=0.1e-6)
    assert tr.cross_track_max_m == pytest.approx(12e-6, abs=0.2e-6)


SQ = np.array([[105, 0], [105, 100], [5, 100], [5, 0]]) * 1e-6


def _square(law="corner", camera=None, name="table1", rate=25.0):
    from mml_field_controller.guidance import GuidanceSettings
    from mml_field_controller.loop import closed_loop, rig_configs
    from mml_sim.model import ChainModel, preset
    m = ChainModel(preset(name))
    g = GuidanceSettings.for_rig(m.params, 8.0, law=law,
                                 lookahead_m=10e-6 if law == "corner" else 20e-6)
    r = closed_loop(m, SQ, g, *rig_configs(feedback_rate_hz=rate), t_end=170.0, camera=camera,
                    y0=m.straight_state(-20e-6, 0.0, 0.0), stop_when_done=False)
    return measure(r["t"], r["xy"], SQ, period=P, tolerance_m=5e-6)


def check_targets(tr):
    """Issue 17's targets on the 100 um square: cross-track RMS <= 8 um,
    maximum <= 25 um, every waypoint in order, final rest <= 5 um."""
    assert tr.reached_in_order, tr.arrivals_s
    assert tr.cross_track_rms_m <= 8e-6, tr.as_dict()
    assert tr.cross_track_max_m <= 25e-6, tr.as_dict()
    assert tr.final_error_m <= 5e-6 and tr.final_drift_m < 1e-9, tr.as_dict()


def test_the_corner_law_meets_the_tracking_targets():
    """Table 1 at 8 Hz, start off the waypoints, measured from the true head
    path: the corner law with the generator's 2 s fade-out at the end."""
    check_targets(_square())


def test_the_targets_hold_with_camera_feedback():
    """30 Hz frames, 50 ms latency, 1 um noise (the law sees only those)."""
    from mml_sim.model.tracking import Camera
    check_targets(_square(camera=Camera(30.0, 0.05, 1e-6), rate=100.0))


def test_the_old_line_of_sight_law_for_comparison():
    """law=lookahead, the law before: every waypoint in order, but the head
    swings out ~70 um at each corner (what the corner law removes)."""
    tr = _square(law="lookahead")
    assert tr.reached_in_order
    assert 25e-6 < tr.cross_track_rms_m < 40e-6 and 60e-6 < tr.cross_track_max_m < 80e-6
    assert all(60e-6 < o < 80e-6 for o in tr.corner_overshoot_m)
