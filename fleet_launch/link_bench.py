"""The fleet on a bad link: the simulator and allocator on one host, the agents on another, with
packet loss, a partition, a paused or a killed agent; every mission against the one-host run.

    python scripts/bench_link.py                      # every case: clean, loss10, loss25, partition, pause, kill
    python scripts/bench_link.py --cases loss10,kill --duration 60
    fleet-bench-link --out runs/link.json             # the same, as an entry point

The two hosts are network namespaces on this machine (``fleet_launch.netns``; needs root, ``ip``
and ``nft``), each half of the fleet started by ``run_fleet.py --only ... --discovery subnet``
as README "Several machines" says.  Cases:

* ``clean``: the split without faults; ``lossP``: P % of the packets dropped on both sides of
  the link, at random, for the whole mission;
* ``partition``: the link cut both ways for ``--fault-s`` seconds from tick ``--fault-at``;
* ``pause``: agent 1's process stopped (SIGSTOP) for ``--fault-s`` seconds, then continued;
* ``kill``: agent 2's process killed (SIGKILL) at tick ``--fault-at``.

For each: both hosts' exit statuses, the wall time, whether ``trajectories.csv`` equals the
one-host run's byte for byte, the vehicles declared lost, and for ``kill`` how long after the
kill the simulator declared the vehicle lost (from the time stamps of its log) and how far the
survivors ended from their exits.  ``--diagnostics`` also keeps one ``/diagnostics`` echo taken
during the first lossy case.  A bad argument exits 2 with one line.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a Ctrl-C while importing is one line, not a traceback

# isort: split

import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from fleet_cli.args import (OneLineParser, fail, positive_int, positive_seconds, prog_name, split_list,
                            writable_dir, writable_file)
from fleet_cli.ros_env import check_domain, check_domain_range, rmw_choice
from fleet_sim.records import last_recorded_tick

from .calibrate import calibration, calibration_line
from .netns import NetnsUnavailable, TwoHosts
from .procfs import child_pid
from .supervise import ROOT

PROG, ENTRY_POINT = "bench_link.py", "fleet-bench-link"
CASES = ("clean", "loss10", "loss25", "partition", "pause", "kill")
_CASE = re.compile(r"clean|loss(\d{1,2})|partition|pause|kill")
_LOG_LOST = re.compile(r"\[(\d+\.\d+)\] \[fleet_sim\]: uav_(\d+)\b.*declared lost")


def parse_args(argv):
    ap = OneLineParser(prog=prog_name(PROG, ENTRY_POINT), description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated (default {','.join(CASES)}; "
                    "lossP for any P in 1..99)")
    ap.add_argument("--n", type=positive_int, default=4, help="vehicles (default 4)")
    ap.add_argument("--duration", type=positive_seconds, default=120.0, help="mission time in s (default 120)")
    ap.add_argument("--seed", type=int, default=43, help="scenario seed (default 43)")
    ap.add_argument("--config", default="D", help="configuration (default D)")
    ap.add_argument("--paper-density", action="store_true",
                    help="field of side 78 sqrt(n / 4) m with n exits (the paper's density), as bench_perf's sweep")
    ap.add_argument("--fault-at", type=positive_int, default=40, help="tick at which a fault starts (default 40)")
    ap.add_argument("--fault-s", type=positive_seconds, default=10.0,
                    help="seconds a partition or a pause lasts (default 10)")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS domain (default $ROS_DOMAIN_ID, else 214: clear of the 1-200 the test suite draws from)")
    ap.add_argument("--timeout", type=positive_seconds, default=600.0, help="wall limit per mission in s (default 600)")
    ap.add_argument("--diagnostics", action="store_true", help="keep one /diagnostics echo of the first lossy case")
    ap.add_argument("--out", default=None, metavar="FILE.json", help="also write the figures as JSON")
    ap.add_argument("--runs-dir", default=None, metavar="DIR", help="keep the missions' files here")
    return ap.parse_args(argv)


def check_cases(text: str) -> list[str]:
    cases = split_list(text, "--cases")
    for c in cases:
        m = _CASE.fullmatch(c)
        if m is None or (m.group(1) is not None and not 1 <= int(m.group(1)) <= 99):
            raise ValueError(f"--cases: unknown case {c!r}; known: clean, lossP (P in 1..99), partition, pause, kill")
    return cases


def mission_args(a) -> list[str]:
    out = ["--n", str(a.n), "--duration", repr(a.duration), "--seed", str(a.seed), "--config", a.config, "--quiet"]
    if a.paper_density:
        out += ["--exits", str(a.n), "--set", f"field_size_m={round(78.0 * math.sqrt(a.n / 4.0), 6)!r}"]
    return out


def _env(domain: int) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")


def _run_fleet(prefix: list[str], args: list[str], out: Path, domain: int, log: Path) -> subprocess.Popen:
    fh = open(log, "w")
    return subprocess.Popen([*prefix, sys.executable, "-m", "fleet_launch.run_fleet", *args, "--out", str(out)],
                            stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=_env(domain),
                            cwd=str(ROOT))


def agent_pid(orchestrator: int, i: int) -> int | None:
    """The pid of uav_agent_<i>'s process among an orchestrator's children."""
    return child_pid(orchestrator, f"uav_agent_{i}")


def run_case(case: str, a, hosts: TwoHosts, domain: int, tmp: Path, ref_csv: Path, diag: dict) -> dict:
    """One split mission with ``case``'s fault; its figures."""
    out = tmp / case
    m = _CASE.fullmatch(case)
    loss = int(m.group(1)) if m.group(1) else 0
    hosts.set_loss(loss)
    split = [*mission_args(a), "--discovery", "subnet"]
    t0 = time.monotonic()
    sim = _run_fleet(hosts.exec_prefix(hosts.a), [*split, "--only", "sim,allocator"], out, domain,
                     tmp / f"{case}_sim_host.log")
    # the pause and kill cases stop one vehicle's computer: one process per vehicle for them
    own = ["--agents-per-process", "1"] if case in ("pause", "kill") else []
    agents = _run_fleet(hosts.exec_prefix(hosts.b), [*split, "--only", "agents", *own], tmp / f"{case}_agents",
                        domain, tmp / f"{case}_agents_host.log")
    fault: dict = {}
    echo = None
    try:
        while sim.poll() is None and time.monotonic() - t0 < a.timeout:
            tick = last_recorded_tick(out / "trajectories.csv")
            if a.diagnostics and loss and not diag and echo is None and tick is not None and tick >= 5:
                echo = threading.Thread(target=_echo_diagnostics, args=(hosts, domain, diag), daemon=True)
                echo.start()
            if tick is not None and tick >= a.fault_at and not fault:
                fault = _inject(case, a, hosts, agents.pid)
            time.sleep(0.05)
    finally:
        hosts.partition(False)
        for q in (sim, agents):
            try:
                q.wait(timeout=max(1.0, a.timeout - (time.monotonic() - t0)))
            except subprocess.TimeoutExpired:
                q.kill()
                q.wait()
    wall = time.monotonic() - t0
    if echo is not None:
        echo.join(30)
    rec: dict = {"case": case, "loss_pct": loss, "sim_host_exit": sim.returncode, "agents_host_exit": agents.returncode,
                 "wall_s": round(wall, 2)}
    summary_path = out / "summary.json"
    s = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    csv_path = out / "trajectories.csv"
    rec["identical_to_one_host"] = csv_path.exists() and csv_path.read_bytes() == ref_csv.read_bytes()
    rec["ticks"] = s.get("ticks")
    rec["lost_vehicles"] = [x["vehicle"] for x in s.get("lost_vehicles", [])]
    if case == "kill" and "killed_at" in fault:
        rec["declared_lost_after_s"] = _lost_after(out / "logs" / "fleet_sim.log", 2, fault["killed_at"])
        d = s.get("d_exit_m", [])
        rec["survivors_d_exit_max_m"] = max((x for x in d if x is not None), default=None)
    rec.update({k: v for k, v in fault.items() if k != "killed_at"})
    return rec


def _inject(case: str, a, hosts: TwoHosts, agents_orchestrator: int) -> dict:
    """Start ``case``'s fault now; partitions and pauses end by themselves after --fault-s."""
    if case == "partition":
        hosts.partition(True)
        threading.Timer(a.fault_s, hosts.partition, args=(False,)).start()
        return {"fault": f"link cut for {a.fault_s:g} s"}
    if case in ("pause", "kill"):
        i = 1 if case == "pause" else 2
        pid = agent_pid(agents_orchestrator, i)
        if pid is None:
            return {"fault": f"uav_agent_{i} not found"}
        if case == "kill":
            os.kill(pid, signal.SIGKILL)
            return {"fault": f"uav_agent_{i} SIGKILLed", "killed_at": time.time()}
        os.kill(pid, signal.SIGSTOP)
        threading.Timer(a.fault_s, os.kill, args=(pid, signal.SIGCONT)).start()
        return {"fault": f"uav_agent_{i} stopped for {a.fault_s:g} s"}
    return {"fault": "none" if case == "clean" else f"{case[4:]} % loss"}


def _lost_after(log: Path, vehicle: int, killed_at: float) -> float | None:
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return None
    for m in _LOG_LOST.finditer(text):
        if int(m.group(2)) == vehicle:
            return round(float(m.group(1)) - killed_at, 3)
    return None


def _echo_diagnostics(hosts: TwoHosts, domain: int, diag: dict) -> None:
    env = dict(_env(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    r = subprocess.run([*hosts.exec_prefix(hosts.b), sys.executable, "-m", "fleet_inspect.cli", "topic", "echo",
                        "/diagnostics", "--once", "--timeout", "20"], capture_output=True, text=True, timeout=60,
                       env=env, cwd=str(ROOT))
    diag["echo"] = r.stdout


def print_rows(rows: list[dict]) -> None:
    print("\n| case | fault | exits (sim host, agents host) | wall s | identical to one host | lost | "
          "declared lost after s | survivors' worst d_exit m |")
    print("| --- | --- | --- | ---: | --- | --- | ---: | ---: |")
    for r in rows:
        d = r.get("survivors_d_exit_max_m")
        print(f"| {r['case']} | {r.get('fault', '')} | {r['sim_host_exit']}, {r['agents_host_exit']} | "
              f"{r['wall_s']:.1f} | {'yes' if r['identical_to_one_host'] else 'no'} | "
              f"{','.join(f'uav_{v}' for v in r['lost_vehicles']) or '-'} | {r.get('declared_lost_after_s', '')} | "
              f"{'' if d is None else f'{d:.2f}'} |")


def main(argv=None) -> int:
    prog = prog_name(PROG, ENTRY_POINT)
    a = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        cases = check_cases(a.cases)
        rmw_choice()
        env_domain = check_domain(os.environ.get("ROS_DOMAIN_ID"))
        domain = a.domain_id if a.domain_id is not None else (214 if env_domain is None else env_domain)
        check_domain_range(domain, 1)
        from fleet_core.params import MissionParams
        MissionParams(n_vehicles=a.n, duration_s=a.duration, seed=a.seed, config=a.config,
                      **({"n_exits": a.n, "field_size_m": round(78.0 * math.sqrt(a.n / 4.0), 6)}
                         if a.paper_density else {}))
        if any(c != "clean" for c in cases) and TwoHosts.faults_available() is not None:
            raise ValueError(TwoHosts.faults_available())
        if a.out:
            writable_file(a.out, "--out")
        tmp = writable_dir(a.runs_dir, "--runs-dir") if a.runs_dir else Path(tempfile.mkdtemp(prefix="bench_link_"))
        hosts = TwoHosts(str(os.getpid() % 10000))
    except (ValueError, NetnsUnavailable) as exc:
        return fail(prog, str(exc))
    print(f"bench_link: {len(cases)} cases, {a.n} UAVs, config {a.config}, seed {a.seed}, {a.duration:g} s; "
          f"ROS domain {domain}; missions in {tmp}", flush=True)
    cal = calibration()
    print(calibration_line(cal), flush=True)
    ref = tmp / "one_host"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "fleet_launch.run_fleet", *mission_args(a), "--out", str(ref)],
                       capture_output=True, text=True, env=_env(domain), cwd=str(ROOT), timeout=a.timeout)
    if r.returncode != 0:
        return fail(prog, f"the one-host reference run failed ({r.returncode}): {r.stderr.strip()[-300:]}", 1)
    print(f"  one host: {time.monotonic() - t0:.1f} s", flush=True)
    rows, diag = [], {}
    with hosts:
        for case in cases:
            rows.append(run_case(case, a, hosts, domain, tmp, ref / "trajectories.csv", diag))
            print(f"  {case}: {rows[-1]['wall_s']:.1f} s, identical {rows[-1]['identical_to_one_host']}", flush=True)
    print_rows(rows)
    if diag.get("echo"):
        print("\none /diagnostics message during the first lossy case (scripts/ros2 topic echo /diagnostics --once):\n")
        print(diag["echo"])
    if a.out:
        Path(a.out).write_text(json.dumps({"calibration": cal, "cases": rows, "diagnostics_echo": diag.get("echo")},
                                          indent=1) + "\n")
    return 0 if all(r["sim_host_exit"] == 0 for r in rows if r["case"] != "kill") else 1


if __name__ == "__main__":
    raise SystemExit(main())
