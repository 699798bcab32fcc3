"""Smoke tests of the benchmark scripts and the campaign aggregation they rely on.

The aggregation is checked against numbers computed by hand; the scripts end to end with
tiny settings (2 missions of 20 s, 10 s scaling missions), so that the file stays well under
a minute on a loaded 2-core machine.
"""
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet_results import campaign

ROOT = Path(__file__).resolve().parent.parent


def _rec(config, seed, expl, danger, d_exit, min_sep, worst=None):
    return {"config": config, "seed": seed, "expl_pct": expl, "danger": danger, "d_exit_mean_m": d_exit,
            "d_exit_max_m": worst, "min_separation_m": min_sep}


@pytest.mark.unit
def test_mean_and_sample_std_by_hand():
    # the textbook example: population std 2, sample std sqrt(32 / 7)
    m, s = campaign.mean_std([2, 4, 4, 4, 5, 5, 7, 9])
    assert m == pytest.approx(5.0)
    assert s == pytest.approx(math.sqrt(32 / 7)) and s == pytest.approx(2.13809, abs=1e-5)
    assert campaign.mean_std([3.5]) == (3.5, None)
    assert campaign.mean_std([None, None]) == (None, None)


@pytest.mark.unit
def test_the_loop_is_read_off_the_simulators_log(tmp_path):
    from fleet_sim.records import loop_stamps
    log = tmp_path / "fleet_sim.log"
    log.write_text("[INFO] [1798073500.250000000] [fleet_sim]: scenario seed 1: 4 vehicles; waiting for the fleet\n"
                   "[INFO] [1798073500.500000000] [fleet_sim]: fleet ready: tick 0\n"
                   "[WARN] [1798073500.600000000] [uav_agent_0]: mission complete (not the simulator's)\n"
                   "[INFO] [1798073501.750000000] [fleet_sim]: mission complete at tick 300: Expl 57.3 %\n")
    assert loop_stamps(log) == (1798073500.5, 1798073501.75)
    log.write_text("[INFO] [1798073500.500000000] [fleet_sim]: fleet ready: tick 0\n")     # cut short
    assert loop_stamps(log) is None and loop_stamps(tmp_path / "missing.log") is None


@pytest.mark.unit
def test_the_fleet_s_loop_cpu_counts_each_process_once_by_hand(tmp_path):
    from fleet_launch.bench import cpu_account, fleet_loop_cpu

    def rec(pid, cpu, first=0, last=300, host="a"):
        return {"first_tick": first, "last_tick": last, "process_cpu_s": cpu, "host": host, "pid": pid}
    assert fleet_loop_cpu(tmp_path) is None                              # no summary: nothing to add up
    (tmp_path / "summary.json").write_text(json.dumps({"ticks": 300, "loop_cpu": rec(10, 0.3)}))
    (tmp_path / "exit_allocator.json").write_text(json.dumps({"rounds": [], "loop_cpu": rec(11, 0.03)}))
    # agents 0 and 1 share process 12 (a group): the one that heard more ticks gives its figure;
    # agent 2 runs on another host with a pid that is the simulator's there
    for i, r in enumerate([rec(12, 0.5), rec(12, 0.49, 0, 299), rec(10, 0.45, host="b")]):
        (tmp_path / f"agent_{i}.json").write_text(json.dumps({"vehicle": i, "loop_cpu": r}))
    got = fleet_loop_cpu(tmp_path)
    assert [(q["nodes"], q["cpu_s"], q["ticks"]) for q in got["processes"]] == [
        (["fleet_sim"], 0.3, 300), (["exit_allocator"], 0.03, 300), (["uav_agent_0", "uav_agent_1"], 0.5, 300),
        (["uav_agent_2"], 0.45, 300)]
    assert got["cpu_s"] == pytest.approx(1.28) and got["ticks"] == 300
    # 1.28 s over 300 ticks: 4.267 ms a tick, of which 0.54 s of solves (1.8 ms): 2.467 ms
    # outside them, 1.370 x the solve CPU; a loop of 0.8 s on 2 cores offers 1.6 s: 80 % busy
    a = cpu_account(got, 0.54, 0.8, 2)
    assert a["cpu_ms_per_tick"] == pytest.approx(4.2667, abs=1e-4) and a["solve_cpu_ms_per_tick"] == pytest.approx(1.8)
    assert a["outside_ms_per_tick"] == pytest.approx(2.4667, abs=1e-4)
    assert a["outside_over_solve"] == pytest.approx(1.3704, abs=1e-4) and a["cores_busy"] == pytest.approx(0.8)
    assert a["processes_ms_per_tick"] == {"fleet_sim": pytest.approx(1.0), "exit_allocator": pytest.approx(0.1),
                                          "uav_agent_0,uav_agent_1": pytest.approx(1.6667, abs=1e-4),
                                          "uav_agent_2": pytest.approx(1.5)}
    assert cpu_account(got, 0.0, 0.8, 2) is None and cpu_account(None, 0.54, 0.8, 2) is None


@pytest.mark.unit
def test_each_vehicle_s_cpu_per_tick_is_its_share_of_its_process_by_hand(tmp_path):
    from fleet_launch.bench import agent_cpu_per_tick_ms

    def write(i, loop_cpu, agents=1):
        (tmp_path / f"agent_{i}.json").write_text(json.dumps({"vehicle": i, "process_agents": agents,
                                                              "loop_cpu": loop_cpu}))
    # a process of two agents: 0.6 s over ticks 0 .. 300 is 2 ms a tick, 1 ms each; one alone,
    # 0.45 s over ticks 10 .. 310: 1.5 ms; one that never heard a tick, or only one, has no figure
    write(0, {"first_tick": 0, "last_tick": 300, "process_cpu_s": 0.6}, 2)
    write(1, {"first_tick": 0, "last_tick": 300, "process_cpu_s": 0.6}, 2)
    write(2, {"first_tick": 10, "last_tick": 310, "process_cpu_s": 0.45})
    write(3, None)
    write(4, {"first_tick": 7, "last_tick": 7, "process_cpu_s": 0.0})
    assert agent_cpu_per_tick_ms(tmp_path) == [pytest.approx(1.0), pytest.approx(1.0), pytest.approx(1.5)]


@pytest.mark.unit
def test_aggregation_and_markdown_rows_by_hand():
    records = [
        _rec("A", 1, 10.0, True, 1.0, 3.5, 1.25),
        _rec("A", 2, 20.0, False, None, 12.0),      # every vehicle lost: no d_exit
        _rec("A", 3, 30.0, False, 3.0, 9.0, 4.5),
        _rec("E", 1, 55.0, False, 0.5, 9.0),
        _rec("Z", 1, 99.0, True, 9.9, 0.1),         # not asked for: ignored
    ]
    rows = campaign.aggregate(records, ["A", "L", "E"])
    a, l, e = rows
    assert (a.config, a.missions) == ("A", 3)
    assert a.expl_mean == pytest.approx(20.0) and a.expl_std == pytest.approx(10.0)
    assert a.danger_pct == pytest.approx(100.0 / 3.0)
    assert a.d_exit_mean == pytest.approx(2.0) and a.d_exit_std == pytest.approx(math.sqrt(2.0))
    assert a.min_sep_min == pytest.approx(3.5) and a.d_exit_worst == pytest.approx(4.5)
    assert l.missions == 0 and l.expl_mean is None and l.danger_pct is None
    assert campaign.table_row(a) == \
        "| A | 3 | 20.0 (10.0) | 20.9 (3.0) | \u2013 | \u2013 | 33.3 | 1.4 | 2.00 (1.41) | 4.2 (0.2) | 4.50 | 3.50 |"
    # no paper figure for L or E, and no std from a single mission: dashes
    assert campaign.table_row(e) == \
        "| E | 1 | 55.0 (\u2013) | \u2013 | \u2013 | \u2013 | 0.0 | \u2013 | 0.50 (\u2013) | \u2013 | \u2013 | 9.00 |"
    assert campaign.table_row(l) == "| L | 0 |" + " \u2013 |" * 10
    table = campaign.markdown_table(rows).splitlines()
    assert table[0] == campaign.TABLE_HEADER and table[1].count("---") == 12 and len(table) == 5
    # with the missions' parameters, the ceiling: 1200 m of lanes on the 78 m field
    from fleet_core.coverage import ceiling
    from fleet_core.params import MissionParams
    params = MissionParams().to_dict()
    g = campaign.aggregate([{**_rec("G", s, x, False, 0.1, 7.0), "params": params} for s, x in ((1, 66.0), (2, 70.0))],
                           ["G"])[0]
    expected = ceiling(78.0, params["d_grid"], 5.0, 1200.0)[0]
    assert g.ceiling == pytest.approx(expected) and 77.0 < expected < 81.0
    assert g.of_ceiling == pytest.approx(100.0 * 68.0 / expected)
    assert f"| {expected:.1f} | {100.0 * 68.0 / expected:.1f} |" in campaign.table_row(g)


@pytest.mark.unit
def test_the_paper_figures_are_table_3():
    assert campaign.PAPER_TABLE3["C"] == {"expl": (58.3, 3.2), "danger_pct": 11.4, "d_exit": (6.2, 1.7)}
    assert set(campaign.PAPER_TABLE3) == {"A", "B", "C", "D"}
    # the danger column counts missions out of 70 (D's 8.5 being 6/70 truncated)
    for c, n in (("A", 1), ("B", 4), ("C", 8), ("D", 6)):
        assert math.floor(1000 * n / 70) / 10 == campaign.PAPER_TABLE3[c]["danger_pct"]


@pytest.mark.unit
def test_mission_record_seeds_progress_and_atomic_files(tmp_path):
    summary = {"config": "C", "seed": 4, "expl_pct": 57.5, "danger": False, "min_separation_m": float("inf"),
               "min_separation_tick": -1, "d_exit_m": [0.5, float("nan"), 1.5], "d_exit_mean_m": 1.0,
               "reassignments": [0, 2, 1], "lost_vehicles": [], "ticks": 300, "interrupted": False,
               "wall_s": 12.5, "solve_ms": [1.0, 2.0, 3.0, 4.0], "solve_cpu_ms": [1.0, 1.0, 1.0, 5.0],
               "params": {"duration_s": 300.0}}
    r = campaign.mission_record(summary)
    assert r["min_separation_m"] is None and r["d_exit_m"] == [0.5, None, 1.5]
    assert r["d_exit_max_m"] == 1.5 and r["reassignments_total"] == 3 and r["vehicle_steps"] == 4
    assert r["solve_ms_median"] == pytest.approx(2.5) and r["solve_cpu_ms_median"] == pytest.approx(1.0)
    assert r["solve_ms_p95"] == pytest.approx(3.85)       # linear: position 0.95 * 3 = 2.85 -> 3 + 0.85
    path = tmp_path / campaign.record_name("C", 4)
    campaign.write_json_atomic(r, path)
    assert campaign.load_record(path) == r and [f.name for f in tmp_path.iterdir()] == ["C_seed4.json"]
    path.write_text("{trunc")
    assert campaign.load_record(path) is None
    assert campaign.param_differences({"duration_s": 20.0, "n": 4, "gone": 1}, {"duration_s": 300.0, "n": 4}) == \
        ["duration_s 20.0 on disk, 300.0 now"]
    # a parameter newer than the record counts at its default
    assert campaign.param_differences({}, {"new": 2.0}, {"new": 2.0}) == []
    assert campaign.param_differences({}, {"new": 3.0}, {"new": 2.0}) == ["new 2.0 on disk, 3.0 now"]
    assert campaign.mission_seeds(5, 3) == [5, 6, 7]


@pytest.mark.unit
def test_progress_in_a_log_is_one_line_per_mission():
    """Off a terminal (a log, CI) the campaign's bar is a plain line per finished mission: this
    run's count over the whole campaign's, failures beside it, notes on lines of their own."""
    import io

    from fleet_launch.progress import Progress
    log = io.StringIO()
    bar = Progress(10, initial=3, unit="mission", desc="table3", file=log)
    bar.step()
    bar.note("failed: C seed 5: worker 0 died")
    bar.step(done=False)
    bar.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 3 and "\r" not in log.getvalue()
    assert lines[0].startswith("table3:") and "4/10" in lines[0]
    assert lines[1] == "failed: C seed 5: worker 0 died"
    assert "4/10" in lines[2] and "1 failed" in lines[2]          # a failure is not done
    # a mission's bar off a terminal is silent: run_fleet.py asks for no lines
    quiet = io.StringIO()
    tick_bar = Progress(300, unit="tick", file=quiet, lines_when_not_a_tty=False)
    tick_bar.advance_to(120)
    tick_bar.close()
    assert quiet.getvalue() == ""


def _run(script, *args, timeout=120):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], capture_output=True,
                          text=True, timeout=timeout, cwd=str(ROOT), env=env)


@pytest.mark.system
def test_campaign_end_to_end_and_resume(tmp_path, ros_domain):
    out = tmp_path / "t3"
    args = ["--configs", "C", "--missions", "2", "--seed", "1", "--set", "duration_s=20", "--workers", "2",
            "--domain-base", str(ros_domain), "--out", str(out)]
    r = _run("benchmark_table3.py", *args)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "0 done, 2 to run" in r.stdout
    files = sorted((out / "missions").glob("*.json"))
    assert [f.name for f in files] == ["C_seed1.json", "C_seed2.json"]
    recs = [json.loads(f.read_text()) for f in files]
    for seed, rec in zip((1, 2), recs):
        assert rec["config"] == "C" and rec["seed"] == seed and rec["ticks"] == 20
        assert rec["params"]["duration_s"] == 20.0 and rec["vehicle_steps"] == 4 * 20
        assert 0.0 < rec["expl_pct"] < 100.0 and rec["solve_cpu_ms_median"] > 0.0
        assert rec["danger"] == (rec["min_separation_m"] < 4.0)
        assert rec["d_exit_mean_m"] == pytest.approx(sum(rec["d_exit_m"]) / 4)
    mtimes = [f.stat().st_mtime_ns for f in files]

    again = _run("benchmark_table3.py", *args)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "2 done, 0 to run" in again.stdout
    assert [f.stat().st_mtime_ns for f in files] == mtimes

    with open(out / "missions.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(row["config"], row["seed"]) for row in rows] == [("C", "1"), ("C", "2")]
    assert [float(row["expl_pct"]) for row in rows] == pytest.approx([rec["expl_pct"] for rec in recs])
    md = (out / "table3.md").read_text()
    assert campaign.TABLE_HEADER in md
    mean, std = campaign.mean_std([rec["expl_pct"] for rec in recs])
    danger = 50.0 * sum(rec["danger"] for rec in recs)
    row_c = next(line for line in md.splitlines() if line.startswith("| C |"))
    ceil = campaign.mission_ceiling(recs[0]["params"])          # these missions' own ceiling
    assert row_c.startswith(f"| C | 2 | {mean:.1f} ({std:.1f}) | 58.3 (3.2) | {ceil:.1f} | "
                            f"{100.0 * mean / ceil:.1f} | {danger:.1f} | 11.4 |")
    assert campaign.TABLE_HEADER in again.stdout and row_c in again.stdout      # printed too
    assert (out / "table3.png").stat().st_size > 10_000

    # Ctrl-C while the outputs are written (all that a finished campaign does): they are written
    # whole all the same, and the status says it was interrupted (it raised into them)
    (out / "table3.png").unlink()
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "benchmark_table3.py"), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=str(ROOT),
                            env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert "2 done, 0 to run" in proc.stdout.readline()
    time.sleep(0.2)                   # in write_outputs: matplotlib's import alone takes longer
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.strip().endswith("2 of 2 missions on disk; the outputs written"), err
    assert (out / "table3.png").stat().st_size > 10_000 and row_c in (out / "table3.md").read_text()

    # the same --out with other parameters is refused, not mixed in
    other = _run("benchmark_table3.py", *args[:-2], "--out", str(out), "--set", "dt_s=0.5")
    assert other.returncode == 2 and "dt_s 1.0 on disk, 0.5 now" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1


@pytest.mark.system
def test_a_campaign_whose_workers_cannot_start_ends_with_one_line(tmp_path, ros_domain):
    """Workers that die before their first mission (here rclpy fails to import in them) are not
    started again forever: after MAX_UNBORN_WORKERS the campaign exits 1, saying what they died of."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import sys\n"
        "if '--multiprocessing-fork' in sys.argv:\n"
        "    class _Broken:\n"
        "        def find_spec(self, name, path=None, target=None):\n"
        "            if name == 'rclpy':\n"
        "                raise ImportError('rclpy is broken in this worker')\n"
        "    sys.meta_path.insert(0, _Broken())\n")
    out = tmp_path / "t3"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark_table3.py"), "--configs", "A,C",
                        "--missions", "1", "--workers", "2", "--domain-base", str(ros_domain), "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=str(ROOT), env=env, check=False)
    assert r.returncode == 1, r.stderr[-2000:]
    assert time.monotonic() - t0 < 60
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "2 missions not flown" in err[0] and "before their first mission" in err[0]
    assert "ImportError: rclpy is broken in this worker" in err[0] and "worker_" in err[0]
    assert not list((out / "missions").glob("*.json"))


@pytest.mark.parametrize("bad", [["--configs", "C,Q"], ["--set", "seed=4"], ["--missions", "0"],
                                 ["--set", "duration_s=-3"], ["--workers", "two"], ["--out", "/proc/x"]])
@pytest.mark.unit
def test_campaign_bad_arguments_exit_2_with_one_line(tmp_path, bad, cli):
    from fleet_launch import table3
    code, out, err = cli(table3.main, ["--out", str(tmp_path / "x"), *bad])
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("benchmark_table3.py: error: ")
    assert not (tmp_path / "x").exists()


@pytest.mark.system
def test_bench_perf_tiny(tmp_path, ros_domain):
    out = tmp_path / "perf.json"
    r = _run("bench_perf.py", "--n", "2", "--duration", "10", "--sizes", "2,4", "--scaling-duration", "5",
             "--domain-id", str(ros_domain), "--out", str(out), timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads(out.read_text())
    fleet = rep["fleet"]
    assert fleet["ticks"] == 10 and fleet["inprocess"]["ticks"] == 10
    rf = fleet["run_fleet"]
    # from outside, the subprocess lasts longer than its own summary's wall time, itself longer than the loop
    assert rf["subprocess_wall_s"] > rf["summary_wall_s"] > rf["loop_s"] > 0
    assert set(rf["nodes"]) == {"fleet_sim", "exit_allocator", "uav_agent_0", "uav_agent_1"}
    for name, node in rf["nodes"].items():
        assert 30.0 < node["peak_rss_mib"] < 2000.0 and node["cpu_s"] > 0.1, name
    assert fleet["run_fleet_numpy"]["kernels"] == ["numpy"]            # the reference path's mission
    cal = fleet["calibration_per_cpu_before_after_ms"]                  # each mission's machine, both ends
    assert list(cal) == ["kernel", "numpy", "numpy_2", "kernel_2"]
    cpus = [str(c) for c in sorted(os.sched_getaffinity(0))]            # the json's keys are strings
    assert all(len(v) == 2 and list(v[0]) == list(v[1]) == cpus for v in cal.values())
    assert all(0 < ms < 1000 for v in cal.values() for end in v for ms in end.values())
    assert fleet["ratios"]["run_fleet_cpu_median_numpy_over_kernel"] > 0
    assert len(fleet["ratios"]["run_fleet_cpu_median_numpy_over_kernel_pairs"]) == 2
    assert fleet["run_fleet_2"]["solve"]["vehicle_steps"] == fleet["run_fleet_numpy"]["solve_2"]["vehicle_steps"] == 20
    # the loop's CPU of each run_fleet.py mission, a process at a time (the two agents: one each)
    for name in ("run_fleet", "run_fleet_2", "run_fleet_numpy"):
        acc = fleet["loop_cpu"][name]
        assert acc["ticks"] == 10 and set(acc["processes_ms_per_tick"]) == {"fleet_sim", "exit_allocator",
                                                                             "uav_agent_0", "uav_agent_1"}
        assert acc["cpu_ms_per_tick"] == pytest.approx(sum(acc["processes_ms_per_tick"].values()))
        assert acc["cpu_ms_per_tick"] > acc["solve_cpu_ms_per_tick"] > 0 and 0.0 < acc["cores_busy"] <= 1.05
    assert len(fleet["ratios"]["run_fleet_numpy_loop_over_solve_cpu_per_core"]) == 2
    loops_n = fleet["run_fleet_numpy"]["loop_s"]
    assert fleet["ratios"]["run_fleet_loop_numpy_over_kernel"] == pytest.approx(
        sum(loops_n) / (rf["loop_s"] + fleet["run_fleet_2"]["loop_s"]))
    assert "the numpy path's loops / the kernel's, both missions each: " in r.stdout
    assert fleet["loop_cpu"]["inprocess"]["ticks"] == 10 and "x the solve CPU (the 1.5x loop target leaves at most 0.5 x" in r.stdout
    for block in (rf["solve"], fleet["run_fleet_numpy"]["solve"], fleet["inprocess"]["solve"]):
        assert block["vehicle_steps"] == 2 * 10
        assert 0 < block["cpu_ms"]["median"] <= block["cpu_ms"]["p95"] <= block["cpu_ms"]["p99"]
    assert [row["n"] for row in rep["scaling"]] == [2, 4]
    for row in rep["scaling"]:
        n = row["n"]
        assert row["ticks"] == 5 and row["vehicle_steps"] == n * 5 and not row["interrupted"]
        assert row["field_size_m"] == pytest.approx(78.0 * math.sqrt(n / 4))
        assert row["per_vehicle_step_ms"] == pytest.approx(1000 * row["loop_s"] / (n * 5))
        assert row["realtime_factor"] == pytest.approx(5 / row["loop_s"]) and row["realtime_factor"] > 0
        assert row["solve_cpu_ms_median"] > 0 and row["peak_rss_mib"] > 50
    assert [row["n"] for row in rep["scaling_processes"]] == [2, 4]
    for row in rep["scaling_processes"]:
        assert row["exit_code"] == 0 and row["ticks"] == 5 and row["lost_vehicles"] == 0
        # one agent process's CPU per tick: at least its solve, and not more than a tick of two cores
        assert 0.5 < row["agent_cpu_ms_per_tick_median"] < 2000.0
        assert row["agent_cpu_ms_per_tick_median"] <= row["agent_cpu_ms_per_tick_max"]
        assert row["realtime_factor"] == pytest.approx(5 / row["loop_s"])
        assert row["outside_over_solve"] > 0 and 0 < row["cores_busy"] <= 1.05
    # the traced mission: 11 ticks sent (0 .. 10), the middle 7 read, two solves each
    trace = fleet["tick_trace"]
    assert trace["plan"]["count"] == 2 * trace["to_first_solve"]["count"] == 2 * 7
    assert trace["tick"]["median_ms"] > trace["agents"]["median_ms"] > trace["plan"]["median_ms"] > 0
    # the CPU of the thread that spans a link, within its wall time; a whole tick of each thread
    assert 0 < trace["plan"]["cpu_median_ms"] <= trace["plan"]["median_ms"] + 0.01
    assert 0 < trace["stepping"]["cpu_median_ms"] <= trace["stepping"]["median_ms"] + 0.01
    assert trace["sim_thread"]["count"] == 7 and trace["agent_thread"]["count"] == 2 * 7
    assert trace["agent_thread"]["cpu_median_ms"] > 0 and trace["sim_thread"]["cpu_median_ms"] > 0
    assert set(fleet["tick_trace_besides"]) == {"sim_ms", "agent_ms"}
    assert "one tick, traced through run_fleet.py" in r.stdout and "besides its solve" in r.stdout
    micro = rep["micro"]
    assert micro["source"] == "fleet" and micro["vehicle_steps"] == 2 * 10
    # the tests run with FLEET_SQP_CODEGEN=off: no compiled variant to set beside the VM
    assert set(micro["kernels"]) == {"numpy", "numba"} and rep["sqp_code"] == {"state": "off"}
    assert {k["sqp_code"] for k in micro["kernels"].values()} == {"vm"}
    for kernel in micro["kernels"].values():
        assert kernel["solve"]["vehicle_steps"] == 2 * 10 and kernel["solve"]["cpu_ms"]["median"] > 0
        # the replay is fed exactly what the nodes had: it gives back every recorded command
        assert kernel["commands_reproduced"] == 2 * 10
        # CasADi's own counts: every solve evaluates the Jacobian at least once, at most once per
        # iteration and once more (MAX_SQP_ITER = 3), each with one QP per iteration
        sqp = kernel["sqp_per_solve"]
        assert 1.0 <= sqp["nlp_jac_fg"]["calls"] <= 4.0 and sqp["QP"]["calls"] <= 3.0
        assert sqp["nlp_hess_l"]["calls"] == pytest.approx(sqp["QP"]["calls"])
        assert all(part["cpu_us"] > 0.0 for part in sqp.values()) and kernel["sqp_build_ms"] > 0.0
    assert micro["max_command_difference"] <= 1e-6 and micro["cpu_median_ratio"] > 0
    # the same two paths in a process with glibc's heap thresholds fixed: the same commands
    fixed = micro["fixed_heap"]
    assert fixed["commands_reproduced"] == {"numpy": 2 * 10, "numba": 2 * 10} and fixed["cpu_median_ratio"] > 0
    assert "with glibc's heap thresholds fixed (MALLOC_MMAP_THRESHOLD_=8388608" in r.stdout
    assert "SQP per solve (CasADi's counters): jac " in r.stdout and "qpOASES" not in r.stdout
    assert "| n | field m | ticks |" in r.stdout and "uav_agent_1" in r.stdout


@pytest.mark.system
@pytest.mark.parametrize("child", ["fleet_launch.run_fleet", "multiprocessing"])
def test_bench_perf_stopped_by_sigterm_leaves_nothing_running(tmp_path, ros_domain, child):
    """SIGTERM to bench_perf.py while a mission runs, through run_fleet.py or in a spawned process
    (the pool had waited for that one's whole mission): it exits 143 within seconds, with no
    process of its own left and its temporary missions removed."""
    from fleet_launch.procfs import children_of

    def tree(pid):
        kids = children_of(pid)
        return kids + [k for kid in kids for k in tree(kid)]

    def cmdline(pid):
        try:
            return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            return ""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", TMPDIR=str(tmp_path))
    # the in-process missions come after the four through run_fleet.py: skip to them with --skip-fleet
    args = (["--n", "2", "--duration", "20000", "--skip-scaling", "--skip-micro"] if child == "fleet_launch.run_fleet"
            else ["--skip-fleet", "--skip-micro", "--sizes", "2", "--scaling-mode", "inprocess",
                  "--scaling-duration", "20000"])
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "bench_perf.py"), *args, "--domain-id",
                             str(ros_domain)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=str(ROOT), env=env)
    # a spawned child first reads this machine's SQP libraries: the mission's is the second one
    wanted = 1 if child == "fleet_launch.run_fleet" else 2
    seen: set = set()
    deadline = time.monotonic() + 90.0
    while len(seen) < wanted:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        seen |= {k for k in children_of(proc.pid) if child in cmdline(k)}
        time.sleep(0.1)
    time.sleep(3.0)                             # into the mission (20000 ticks: a minute at least)
    everyone = tree(proc.pid)
    proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and time.monotonic() - t0 < 20.0, err[-2000:]
    deadline = time.monotonic() + 10.0
    while [k for k in everyone if Path(f"/proc/{k}").exists() and cmdline(k)] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in everyone if Path(f"/proc/{k}").exists() and cmdline(k)], [cmdline(k) for k in everyone]
    assert not list(tmp_path.glob("bench_perf_*"))


@pytest.mark.unit
def test_bench_perf_bad_arguments_exit_2_with_one_line(cli):
    from fleet_launch import bench
    for bad in (["--sizes", "4,0"], ["--sizes", "a"], ["--domain-id", "400"], ["--config", "Q"],
                ["--out", "/nonexistent_dir/perf.json"], ["--out", "/"]):
        code, out, err = cli(bench.main, ["--skip-fleet", *bad])
        assert code == 2 and len(err.strip().splitlines()) == 1, (bad, err)
        assert err.startswith("bench_perf.py: error: ")
    # an --out that cannot be written is refused before the minutes of measuring, not after
    code, out, err = cli(bench.main, ["--skip-fleet", "--out", "/"])
    assert err.strip() == "bench_perf.py: error: --out /: cannot write it (it is a directory)"


@pytest.mark.system
def test_the_middleware_floor_keeps_lockstep_in_both_layouts(ros_domain):
    from fleet_launch import msg_floor
    ticks, n = msg_floor.WARM_TICKS + 70, 3
    one = msg_floor.floor(n, ticks, ros_domain, "one")
    # groups of two, as run_fleet.py would put 3 agents on 2 CPUs: agents 0-1 and 2
    procs = msg_floor.floor(n, ticks, ros_domain, "processes", per_process=2)
    assert one["ok"] and procs["ok"], (msg_floor.floor_line(one), msg_floor.floor_line(procs))
    assert [r["role"] for r in one["roles"]] == ["simulator", "agents 0-2"]
    assert sorted(r["role"] for r in procs["roles"]) == ["agents 0-1", "agents 2-2", "simulator"]
    assert procs["agent_processes"] == 2 and one["agent_processes"] == 0
    for f in (one, procs):
        # every role went through every measured tick: no tick ran ahead of its messages
        assert f["ticks"] == 70 and all(r["ticks"] == 70 for r in f["roles"])
        assert f["ms_per_tick"] == pytest.approx(1000.0 * f["roles"][[r["role"] for r in f["roles"]].index(
            "simulator")]["wall_s"] / 70)
        assert 0.0 < f["ms_per_tick"] < 1000.0 and f["cpu_ms_per_tick"] > 0.0
    # in all, the CPU of every process; in one process, counted once
    assert procs["cpu_ms_per_tick"] == pytest.approx(1000.0 * sum(r["cpu_s"] for r in procs["roles"]) / 70)
    assert one["cpu_ms_per_tick"] == pytest.approx(1000.0 * one["roles"][0]["cpu_s"] / 70)
    with pytest.raises(ValueError, match="more than 50"):
        msg_floor.floor(n, msg_floor.WARM_TICKS, ros_domain, "one")
    with pytest.raises(ValueError, match="layout 'two'"):
        msg_floor.floor(n, ticks, ros_domain, "two")
