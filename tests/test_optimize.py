"""mml-optimize (mml_sim.studies.optimize): the design space against the paper's
designs, the evaluation against the core's own measurement, a known answer
against a dense scan, reproducibility from the seed, the waveform, and the
command line with the mml-sweep re-evaluation in a separate process."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from mml_sim.model import ChainModel, load_params
from mml_sim.model.analysis import cycle_stats, relaxation_time
from mml_sim.model.params import central_joint, multilayer, table1
from mml_sim.fields import Oscillating
from mml_sim.studies import constrained, optimize as opt, waveform_study


def _same(a, b):
    for k in ("lengths", "xi", "eta", "magnetization", "kappa"):
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=1e-12, atol=0)


def test_the_layers_give_the_papers_designs():
    """Uniform Permalloy 100 nm, no coating: Table 1 (EJ = E t^3 w / 12,
    M = Ms t w); 50 nm + 2 x 25 nm Al: the multilayer; the same with joint 5
    uncoated: the central-joint design -- and the decision vectors of the
    space decode to them."""
    _same(opt.build_layers([100e-9] * 10, 0.0), table1())
    _same(opt.build_layers([50e-9] * 10, 25e-9), multilayer())
    _same(opt.build_layers([50e-9] * 10, 25e-9, [5]), central_joint())
    sp = opt.Space()
    _same(opt.decode(opt.vector_of(sp, [1.0] * 5, 0.0), sp).params, table1())
    _same(opt.decode(opt.vector_of(sp, [0.5] * 5, 0.5), sp).params, multilayer())
    d = opt.decode(opt.vector_of(sp, [0.5] * 5, 0.5, 1, [0.5]), sp)
    assert d.uncoated == [5] and d.violation == 0.0
    _same(d.params, central_joint())


def test_thickness_constraint_is_measured():
    sp = opt.Space()
    ok = opt.decode(opt.vector_of(sp, [0.5] * 5, 0.0), sp)       # 50 nm bare: at the bound
    thin = opt.decode(opt.vector_of(sp, [0.3] * 5, 0.0), sp)     # 30 nm bare: 20 nm short
    assert ok.violation == 0.0
    assert thin.violation == pytest.approx(10 * 20e-9 / 50e-9)


def test_relaxation_times_are_the_alignment_modes():
    """The slowest mode is the body's alignment with the mean field:
    26.7 ms for Table 1 and 53.3 ms for the multilayer (issue 14's figures)."""
    assert relaxation_time(ChainModel(table1()), 0.01) == pytest.approx(26.7e-3, rel=3e-3)
    assert relaxation_time(ChainModel(multilayer()), 0.01) == pytest.approx(53.3e-3, rel=3e-3)


def test_evaluation_is_the_cores_cycle_measurement():
    """The objective's speed is docs/science.md's steady speed: the core's
    cycle_stats over the same periods at a tight tolerance agrees to 2e-5."""
    for p, f in ((table1(), 8.0), (multilayer(), 30.0)):
        r = opt.evaluate(p, f)
        cs = cycle_stats(ChainModel(p), Oscillating(0.01, 0.01, f), *r["periods"], rtol=1e-8,
                         atol=1e-10)
        assert r["speed_m_s"] == pytest.approx(abs(cs.speed), rel=2e-5)
        assert abs(r["turn_per_period_rad"]) < 1e-6 and r["max_joint_rad"] < 0.1


def _one_variable_space():
    # one variable: a uniform bare Permalloy tail at 30 Hz, 50..100 nm usable
    return opt.Space(profile_points=1, coat_max_m=0.0, max_uncoated=0,
                     frequency_hz=(30.0, 30.0))


def test_a_one_variable_optimum_is_the_dense_scans():
    """The speed at 30 Hz against a uniform thickness rises then falls
    (maximum near 60 nm: thinner tails bend more, thicker ones pull harder);
    the optimiser's answer lies within one step of a 41-point scan and is
    at least as fast as the scan's best."""
    sp = _one_variable_space()
    ts = np.linspace(0.5, 1.0, 41)
    v = np.array([-opt.objective([t], sp) for t in ts])
    k = int(np.argmax(v))
    assert 0 < k < len(ts) - 1                        # an interior maximum
    assert np.all(np.diff(v[:k + 1]) > 0) and np.all(np.diff(v[k:]) < 0)   # unimodal
    r = opt.optimise(sp, seed=3, budget=80, jobs=1)
    assert abs(r["x"][0] - ts[k]) <= ts[1] - ts[0]
    assert -r["fun"] >= v[k] * (1 - 1e-6)
    # the local stage ends at a KKT point with nothing active (an interior
    # maximum: the gradient itself vanishes), closer to one than where the
    # global stage left it
    assert r["kkt"]["ok"] and r["kkt"]["stationarity"] < 1e-4 and not r["kkt"]["active"]
    assert r["kkt"]["stationarity"] <= r["start_kkt"]["stationarity"]


def test_a_binding_constraint_is_a_kkt_point_with_a_positive_multiplier():
    """At 10 Hz a thinner bare tail is faster all the way down to the 50 nm
    handling minimum: SLSQP from 80 nm ends on that bound (the speed there
    is the 41-point scan's best), and the check finds the thickness
    constraints active with a positive multiplier and nothing left over;
    80 nm itself is not a KKT point."""
    sp = opt.Space(profile_points=1, coat_max_m=0.0, max_uncoated=0, frequency_hz=(10.0, 10.0))
    ts = np.linspace(0.5, 1.0, 11)
    v = np.array([-opt.objective([t], sp) for t in ts])
    assert np.all(np.diff(v) < 0)                         # monotone: the bound binds
    r = constrained.solve(np.array([0.8]), sp, budget=100)
    assert r["x"][0] == pytest.approx(0.5, abs=1e-9)
    assert r["value"] == pytest.approx(v[0], rel=1e-4)
    k = r["kkt"]
    assert k["ok"] and k["stationarity"] < 1e-6
    lam = [m for name, m in k["active"].items() if name.startswith("thickness")]
    assert lam and max(lam) > 1.0 and k["constraints"]["thickness 0"] == pytest.approx(0, abs=1e-9)
    assert not r["start"]["kkt"]["ok"] and not r["start"]["kkt"]["active"]


def test_seeds_agree_and_say_how_far_apart_they_are():
    """Four seeds on the one-variable space: each ends at the same KKT point
    (within 0.5 % of the best, the study's tolerance), as reported."""
    from mml_sim.studies.runner import Study
    sp = _one_variable_space()
    with Study(jobs=1) as st:
        ms = opt.multistart(sp, [1, 2, 3, 4], 40, 1e-5, None, st)
    assert len(ms["runs"]) == 4 and ms["spread"] <= opt.SPREAD_TOL
    assert all(r["kkt"]["ok"] for r in ms["runs"])
    xs = [r["x"][0] for r in ms["runs"]]
    assert max(xs) - min(xs) < 1e-3


def test_a_coating_is_none_or_at_least_the_minimum():
    """The coating is a film of at least coat_min (10 nm) or none: the
    decision vector's 'coated' switch and a thickness from the minimum up;
    a design asking for less is refused."""
    sp = opt.Space()
    assert sp.coat_min_m == 10e-9 and "coated" in sp.labels()
    lab = sp.labels()
    x = opt.vector_of(sp, [0.5] * 5, 0.5)
    x[lab.index("coat")] = 0.0
    assert opt.decode(x, sp).coat_m == pytest.approx(10e-9)
    x[lab.index("coated")] = 0
    assert opt.decode(x, sp).coat_m == 0.0
    with pytest.raises(ValueError, match="outside"):
        opt.vector_of(sp, [0.5] * 5, 0.1)                  # 5 nm
    # coat_min 0: the old continuous coating, no switch
    sp0 = opt.Space(coat_min_m=0.0)
    assert "coated" not in sp0.labels()
    assert opt.decode(opt.vector_of(sp0, [0.5] * 5, 0.1), sp0).coat_m == pytest.approx(5e-9)


def test_results_are_reproducible_from_the_seed():
    """Two runs with the same seed (two worker processes each) give the same
    design and value; another seed gives another path."""
    sp = opt.Space(profile_points=2, coat_max_m=0.0, max_uncoated=0, frequency_hz=(30.0, 30.0))
    a = opt.optimise(sp, seed=5, budget=60, jobs=2)
    b = opt.optimise(sp, seed=5, budget=60, jobs=2)
    c = opt.optimise(sp, seed=6, budget=60, jobs=2)
    assert np.array_equal(a["x"], b["x"]) and a["fun"] == b["fun"]
    assert a["history"] == b["history"] and a["history"] != c["history"]


def test_the_optimiser_works_near_a_wall(tmp_path):
    """Space(wall_height_m): every evaluation swims near the coverslip (the
    objective is the near_wall swimmer's; the decision vector still decodes
    to the free-space design, which best.json holds), the mml-sweep
    re-evaluation runs with --hydro wall and agrees; a wall the head cannot
    clear is refused."""
    from mml_sim.model.walls import near_wall
    kw = dict(profile_points=1, coat_max_m=0.0, max_uncoated=0, frequency_hz=(30.0, 30.0))
    sp, free = opt.Space(wall_height_m=10e-6, **kw), opt.Space(**kw)
    x = [0.8]
    d = opt.decode(x, sp)
    _same(d.params, opt.decode(x, free).params)
    near = opt.evaluate(near_wall(d.params, 10e-6), 30.0)
    assert -opt.objective(x, sp) == pytest.approx(near["speed_m_s"] * 1e6, rel=1e-12)
    assert abs(opt.objective(x, sp) - opt.objective(x, free)) > 0.1      # um/s
    f = tmp_path / "d.json"
    f.write_text(json.dumps(d.params.to_dict()))
    chk = opt.reevaluate_with_sweep(f, 30.0, 0.01, 0.01, tuple(near["periods"]),
                                    hydro=sp.medium())
    assert "--hydro wall" in chk["command"]
    assert chk["speed_m_s"] == pytest.approx(near["speed_m_s"], rel=1e-4)
    pb = constrained.Problem(np.array(x), sp)
    assert pb.value(pb.z0) == pytest.approx(near["speed_m_s"] * 1e6, rel=1e-4)
    with pytest.raises(ValueError, match="clear"):
        opt.Space(wall_height_m=3e-6)


def test_the_optimiser_swims_along_a_side_wall_and_with_stokeslets(tmp_path):
    """Space(hydro=...): every evaluation swims in that medium -- a channel
    side (SideWall) or the hydrodynamic interactions (StokesletSwimmer) --
    as model.medium.build makes it; the objective is that model's speed,
    the constrained stage's too, and mml-sweep re-evaluates the side wall's
    optimum with the same medium; media that do not exist are refused."""
    from mml_sim.model.medium import build
    kw = dict(profile_points=1, coat_max_m=0.0, max_uncoated=0, frequency_hz=(30.0, 30.0))
    x = [0.8]
    free = -opt.objective(x, opt.Space(**kw))
    side = {"hydro": "wall", "side_wall_y_m": -45e-6}
    sp = opt.Space(hydro=side, **kw)
    assert sp.medium() == side
    d = opt.decode(x, sp)
    m = build(d.params, **side)
    assert m.drag.position_dependent
    ref = opt.evaluate(d.params, 30.0, d.bx_t, d.by_t, hydro=side)
    assert -opt.objective(x, sp) == pytest.approx(ref["speed_m_s"] * 1e6, rel=1e-12)
    assert abs(-opt.objective(x, sp) - free) > 0.05                          # um/s
    assert constrained.Problem(np.array(x), sp).value(np.array([0.8])) == \
        pytest.approx(ref["speed_m_s"] * 1e6, rel=1e-4)
    f = tmp_path / "d.json"
    f.write_text(json.dumps(d.params.to_dict()))
    chk = opt.reevaluate_with_sweep(f, 30.0, 0.01, 0.01, tuple(ref["periods"]), hydro=side)
    assert "--side-wall" in chk["command"]
    assert chk["speed_m_s"] == pytest.approx(ref["speed_m_s"], rel=1e-4)
    # the hydrodynamic interactions, coarse (4 per segment, 48 on the head)
    hi = {"hydro": "stokeslet", "points_per_segment": 4, "head_points": 48}
    sh = opt.Space(hydro=hi, **kw)
    r = opt.evaluate(d.params, 30.0, d.bx_t, d.by_t, hydro=hi, rtol=1e-4)
    assert r["evaluated"] and r["speed_m_s"] > 0
    assert -opt.objective(x, sh, rtol=1e-4) == pytest.approx(r["speed_m_s"] * 1e6, rel=1e-12)
    assert abs(r["speed_m_s"] * 1e6 - free) > 0.5          # the interactions change it
    assert opt.sweep_options(hi) == ["--hydro", "stokeslet", "--points-per-segment=4",
                                     "--head-points=48"]
    for bad in ({"side_wall_y_m": -45e-6},                 # no 'hydro'
                {"hydro": "stokeslet", "side_wall_y_m": -45e-6},
                {"hydro": "wall", "wall_height_m": 10e-6}, # the coverslip has its own field
                {"hydro": "wall", "side_wall_y_m": -3e-6}):   # the head cannot clear it
        with pytest.raises(ValueError):
            opt.Space(hydro=bad, **kw)
    with pytest.raises(ValueError):
        opt.Space(hydro={"hydro": "stokeslet"}, wall_height_m=10e-6, **kw)
    assert opt.main(["--out", str(tmp_path / "o"), "--side-wall=-45e-6", "--hydro",
                     "stokeslet"]) == 2
    assert opt.main(["--out", str(tmp_path / "o"), "--points-per-segment", "4"]) == 2


def test_direction_waveform():
    w = waveform_study.DirectionWaveform(0.014, 10.0, [0.3, -0.1], [0.2, 0.05])
    assert np.allclose(w(0.0), [0.014, 0.0])                   # phi(0) = 0
    for t in (0.013, 0.051, 0.087):
        assert np.hypot(*w(t)) == pytest.approx(0.014)          # constant |B|
        h = 1e-7
        np.testing.assert_allclose(w.rate(t), (w(t + h) - w(t - h)) / (2 * h), rtol=1e-6)
    assert w.max_swing() <= 0.3 + 0.1 + 0.2 * 2 + 0.05 * 2 + 1e-12
    # no swing: a constant field, the straight swimmer only aligns and does not swim
    r = opt.evaluate(table1(), 10.0, wave=waveform_study.DirectionWaveform(0.014, 10.0, [0.0], [0.0]))
    assert r["drift_m"] < 1e-12


def test_the_command_line_study(tmp_path):
    """A small run of the whole study: best.json is a swimmer file that the
    swimmer node's params_file and mml-sweep --params read; mml-sweep, run
    here in its own process, gives the optimum's speed (the honesty check);
    result.json has the paper's designs, the sensitivity and the waveform;
    the report section is inserted once and replaced on the next run."""
    out = tmp_path / "o"
    report = tmp_path / "report.md"
    report.write_text("# report\n\ntext before\n")
    cmd = [sys.executable, "-m", "mml_sim.studies.optimize", "--budget", "60", "--seed", "2",
           "--waveform-budget", "24", "--out", str(out), "--report", str(report), "--jobs", "2"]
    for _ in range(2):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    p = load_params(out / "best.json")
    o = res["optimum"]
    sw = subprocess.run([sys.executable, "-m", "mml_sim.studies.sweep", "--params", str(out / "best.json"),
                         "--freqs", repr(o["frequency_hz"]), "--bx", repr(o["design"]["bx_t"]),
                         "--by", repr(o["design"]["by_t"]), "--periods", str(o["periods"][0]),
                         "--steady", str(o["periods"][1]), "--json", "--jobs", "1"],
                        capture_output=True, text=True, timeout=300)
    assert sw.returncode == 0, sw.stderr
    v = abs(json.loads(sw.stdout)["results"][0]["speed_m_s"])
    assert v == pytest.approx(o["speed_m_s"], rel=1e-4)
    assert abs(res["reevaluated"]["relative_difference"]) < 1e-4
    assert p.n_segments == 11 and set(res["paper"]) == {"table1", "multilayer", "central_joint"}
    # the constrained local stage: at least the global stage's value, a KKT
    # point, a coating of none or >= 10 nm
    s0 = res["search"]["seeds"][0]
    assert res["seeds"] == [2] and s0["value"] >= s0["value_global"]
    assert res["kkt"]["ok"] and res["kkt"]["feasible"] and s0["kkt"] == res["kkt"]
    c = o["design"]["al_coating_m"]
    assert c == 0.0 or c >= 10e-9 * (1 - 1e-9)
    assert o["value"] >= max(r["value"] for r in res["paper"].values())
    wf = res["waveform"]
    assert len(res["sensitivity"]) >= 6 and wf["feasible"] and wf["max_swing_rad"] <= math.pi / 2
    # the waveform search starts from the plain swings and never reports less
    assert [b["swing_deg"] for b in wf["baselines"]] == [45, 60, 75, 90]
    assert wf["speed_m_s"] >= max(b["speed_m_s"] for b in wf["baselines"]) * (1 - 1e-9)
    for f in ("thickness_profile.png", "speed_vs_frequency.png", "convergence.png"):
        assert (out / f).stat().st_size > 1000
    text = report.read_text()
    assert text.startswith("# report\n\ntext before\n") and text.count(opt.BEGIN) == 1
    assert "The optimum is" in text and "Sensitivity" in text
    assert "plain sinusoidal swings" in text


def test_the_node_reads_the_optimum(ros, tmp_path):
    from rclpy.parameter import Parameter
    from mml_sim.swimmer_node import SwimmerNode
    d = opt.decode(opt.vector_of(opt.Space(), [0.7, 0.6, 0.5, 0.6, 0.9], 0.2), opt.Space())
    f = tmp_path / "best.json"
    f.write_text(json.dumps(d.params.to_dict()))
    sw = ros.add(SwimmerNode(context=ros.context, parameter_overrides=[
        Parameter("params_file", value=str(f))]))
    assert np.allclose(sw.rig.swimmers.params.kappa, d.params.kappa)


@pytest.mark.parametrize("args,words", [(["--free", "bogus"], "unknown"),
                                        (["--budget", "10"], "at least 50"),
                                        (["--free", "ratio", "--frequency", "-1"], "(0, 1000]"),
                                        (["--seed", "1", "--seeds", "1,2"], "one of them"),
                                        (["--seeds", "1,x"], "comma list"),
                                        (["--seeds", "1,1"], "distinct"),
                                        (["--wall-height", "-1"], "--wall-height"),
                                        (["--wall-height", "3e-6"], "clear")])
def test_bad_options_exit_2(args, words):
    r = subprocess.run([sys.executable, "-m", "mml_sim.studies.optimize", *args], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and words in r.stderr


def test_mml_reproduce_keeps_the_generated_studies(tmp_path):
    """The optimiser's and the hydrodynamics study's sections of the report
    survive a rerun of mml-reproduce (they are longer studies of their own)."""
    from mml_sim.studies import hydro_study as hydro
    rep = tmp_path / "report.md"
    rep.write_text("old\n\n" + opt.BEGIN + "\nA\n" + opt.END + "\n\n" + hydro.BEGIN + "\nB\n" +
                   hydro.END + "\n")
    r = subprocess.run([sys.executable, "-m", "mml_sim.studies.reproduce", "--quick", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    text = rep.read_text()
    assert text.startswith("# Reproduction") and "\nA\n" in text and "\nB\n" in text
    assert text.count(opt.BEGIN) == 1 and text.count(hydro.BEGIN) == 1
