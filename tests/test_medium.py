"""The hydrodynamic settings (issue 14: ``--hydro {rft,wall,stokeslet}``,
``--wall-height``, ``--swimmers``) in the Python API (model.medium.build)
and on mml-sweep's command line."""

import json

import numpy as np
import pytest

from mml_sim.studies import sweep
from mml_sim.model import ChainModel
from mml_sim.model.forces import SideWall
from mml_sim.model.hydro import StokesletSwimmer
from mml_sim.model.medium import HYDRO, build
from mml_sim.model.params import table1


def test_build_gives_each_setting_its_model():
    p = table1()
    assert HYDRO == ("rft", "wall", "stokeslet")
    m = build(p)
    assert isinstance(m, ChainModel) and not m.position_dependent
    assert np.array_equal(m.D, ChainModel(p).D)
    w = build(p, "wall", wall_height_m=7e-6)
    assert not w.position_dependent and np.all(w.params.eta[1:] > p.eta[1:])
    s = build(p, "wall", side_wall_y_m=-45e-6)
    assert isinstance(s.drag, SideWall) and s.position_dependent
    both = build(p, "wall", wall_height_m=7e-6, side_wall_y_m=-45e-6)
    assert np.all(both.drag.eta[1:] > p.eta[1:])        # the side wall on the near-wall params
    assert isinstance(build(p, "stokeslet", points_per_segment=2, head_points=24),
                      StokesletSwimmer)


@pytest.mark.parametrize("kw, msg", [
    (dict(hydro="blake"), "hydro"),
    (dict(hydro="rft", wall_height_m=1e-5), "hydro='wall'"),
    (dict(hydro="wall"), "wall_height_m and/or"),
    (dict(hydro="stokeslet", wall_height_m=1e-5), "free space"),
    (dict(hydro="wall", side_wall_y_m=float("inf")), "finite"),
])
def test_bad_settings_are_refused(kw, msg):
    with pytest.raises(ValueError, match=msg):
        build(table1(), **kw)


def _run(capsys, *args):
    rc = sweep.main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def test_sweep_cli_walls_and_swimmers(capsys):
    """--side-wall changes the drift (Table 1 along a channel side 45 um
    away swims ~25 % faster: the whole 100 um tail feels the wall); --swimmers reports one row per swimmer and
    frequency; a bad combination exits 2 with the reason."""
    common = ("--freqs", "8", "--jobs", "1", "--periods", "4", "--steady", "2", "--json")
    rc, out, _ = _run(capsys, *common)
    free = json.loads(out)["results"][0]["steady_m"]
    rc, out, _ = _run(capsys, *common, "--side-wall=-45e-6")
    d = json.loads(out)
    assert rc == 0 and d["hydro"]["hydro"] == "wall"
    assert 1.15 < d["results"][0]["steady_m"] / free < 1.35
    rc, out, _ = _run(capsys, *common, "--swimmers", "table1", "multilayer@0,60")
    rows = json.loads(out)["results"]
    assert rc == 0 and [r["swimmer"] for r in rows] == ["table1", "multilayer"]
    assert rows[0]["steady_m"] == pytest.approx(free, rel=1e-12)
    assert rows[1]["start_m"] == pytest.approx([0.0, 60e-6])
    rc, _, err = _run(capsys, "--freqs", "8", "--hydro", "stokeslet", "--wall-height", "1e-5")
    assert rc == 2 and "free space" in err
    rc, _, err = _run(capsys, "--freqs", "8", "--swimmers", "table1@x")
    assert rc == 2 and "NAME[@x,y]" in err
