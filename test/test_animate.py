"""The mission GIF: frames replayed from a mission's files, written by scripts/plot_mission.py
(``fleet_results.cli``)."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleet_core.params import MissionParams
from fleet_results import animate
from fleet_results import cli as plot_cli
from fleet_sim.records import read_trajectories

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "plot_mission.py"


@pytest.fixture(scope="module")
def mission_dir(tmp_path_factory):
    """A 20 s, 2-UAV mission with its agents' files, as run_fleet.py leaves them."""
    from fleet_launch.inprocess import run_inprocess
    out = tmp_path_factory.mktemp("mission")

    # module-scoped, so not the per-test ros_domain: a domain of this process above that
    # fixture's 1..200 (Fast DDS allows up to 232)
    run_inprocess(MissionParams(n_vehicles=2, duration_s=20.0, seed=2), out_dir=str(out),
                  domain_id=201 + os.getpid() % 30)
    return out


@pytest.mark.unit
def test_frame_ticks_subsample_and_keep_the_last():
    assert animate.default_every(300) == 2 and len(animate.frame_ticks(300, 2)) == 151
    assert animate.default_every(20) == 1 and animate.frame_ticks(20, 1) == list(range(21))
    assert animate.frame_ticks(7, 3) == [0, 3, 6, 7]
    assert animate.default_every(3000) == 20


@pytest.mark.ros
def test_frames_replay_the_recorded_mission(mission_dir):
    summary = json.loads((mission_dir / "summary.json").read_text())
    cols = read_trajectories(mission_dir / "trajectories.csv")
    m = animate.load_mission(mission_dir, every=1)
    assert m.plans_missing == []
    assert [f.tick for f in m.frames] == list(range(21))
    last = m.frames[-1]
    # the replayed map ends exactly where the simulator's did, and the title says so
    assert last.expl_pct == pytest.approx(summary["expl_pct"], abs=1e-9)
    assert f"Expl {summary['expl_pct']:.1f} %" in last.title and "t = 20 s" in last.title
    assert m.frames[0].expl_pct < m.frames[10].expl_pct < last.expl_pct
    plans = {i: {k: np.array(xy) for k, xy in json.loads((mission_dir / f"agent_{i}.json").read_text())["plans"]}
             for i in range(2)}
    for fr in m.frames:
        rows = cols["tick"] == fr.tick
        assert sorted(fr.poses) == [0, 1]
        for i in range(2):
            r = np.flatnonzero(rows & (cols["vehicle"] == i))[0]
            assert fr.poses[i] == (cols["x"][r], cols["y"][r], cols["psi"][r])
            assert fr.exit_of[i] == int(cols["exit"][r])
            assert fr.trail[i] == fr.tick + 1
            if fr.tick < 20:         # a plan per solved tick, current position first (3 decimals kept)
                np.testing.assert_array_equal(fr.plans[i], plans[i][fr.tick])
                assert len(fr.plans[i]) == 22
                assert np.hypot(*(fr.plans[i][0] - [cols["x"][r], cols["y"][r]])) < 1e-3
            else:
                assert i not in fr.plans            # nobody plans the final tick
        np.testing.assert_array_equal(fr.occupancy, np.bincount(cols["exit"][rows].astype(int), minlength=2))


@pytest.mark.ros
def test_the_script_writes_the_gif(mission_dir, tmp_path, capsys):
    from PIL import Image
    out = tmp_path / "m.gif"
    assert plot_cli.main([str(mission_dir), "--animate", "--every", "3", "--fps", "5", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    with Image.open(out) as im:
        assert im.n_frames == len(animate.frame_ticks(20, 3)) == 8
        assert im.size == animate.FRAME_PX == (448, 392)
        assert im.info["duration"] == 200                 # 5 frames a second
    # the default: DIR/mission.gif, one frame per tick for a short mission
    assert plot_cli.main([str(mission_dir), "--animate"]) == 0
    with Image.open(mission_dir / "mission.gif") as im:
        assert im.n_frames == 21


@pytest.mark.ros
def test_without_agent_files_it_animates_without_paths_and_says_so(mission_dir, tmp_path, capsys):
    from PIL import Image
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("summary.json", "trajectories.csv"):
        shutil.copy(mission_dir / name, bare / name)
    m = animate.load_mission(bare, every=5)
    assert m.plans_missing == [0, 1] and all(not f.plans for f in m.frames)
    assert plot_cli.main([str(bare), "--animate", "--every", "5"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no predicted paths" in err and "animating without them" in err
    with Image.open(bare / "mission.gif") as im:
        assert im.n_frames == 5                           # ticks 0, 5, 10, 15, 20
    # one agent file missing: only that vehicle is named
    shutil.copy(mission_dir / "agent_1.json", bare / "agent_1.json")
    assert animate.load_mission(bare, every=5).plans_missing == [0]


@pytest.mark.parametrize("args, says", [
    (["{missing}", "--animate"], "has no summary.json or trajectories.csv"),
    (["{dir}", "--animate", "--fps", "0"], "--fps"),
    (["{dir}", "--animate", "--every", "0"], "--every"),
    (["{dir}", "--animate", "--out", "{dir}/m.png"], "must end in .gif"),
    (["{dir}", "--every", "2"], "need --animate"),
])
@pytest.mark.ros
def test_bad_input_exits_2_with_one_line(mission_dir, tmp_path, args, says, cli):
    argv = [a.format(missing=tmp_path / "nothing", dir=mission_dir) for a in args]
    code, out, err = cli(plot_cli.main, argv)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and says in err


@pytest.mark.system
def test_a_corrupt_summary_exits_2(mission_dir, tmp_path):
    """Through the script itself: the shim a user runs."""
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(mission_dir / "trajectories.csv", bad / "trajectories.csv")
    (bad / "summary.json").write_text('{"config": "C"}')
    r = subprocess.run([sys.executable, str(SCRIPT), str(bad), "--animate"], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "does not hold a readable mission" in r.stderr



@pytest.mark.unit
def test_the_map_colour_bar_ends_at_g_1_with_the_greys_it_had():
    """G in [0, 1] keeps the greys of Greys over [0, 1.8] (G = 1 mid-grey, paths visible), but the
    colour bar no longer runs on past G = 1."""
    import matplotlib.pyplot as plt

    from fleet_results.figure import map_colours
    cm, greys = map_colours(), plt.get_cmap("Greys")
    for g in (0.0, 0.25, 0.6, 1.0):
        np.testing.assert_allclose(cm(g)[:3], greys(g / 1.8)[:3], atol=0.01)
    assert cm(1.0)[0] > 0.4                  # mid-grey, not black
