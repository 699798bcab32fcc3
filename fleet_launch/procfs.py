"""A process tree's peak memory and CPU time, polled from /proc (Linux), and run_fleet.py run
under that watch (the benchmark's view of a fleet: each node's VmHWM and CPU seconds)."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from .supervise import ROOT

POLL_S = 0.1

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _stat_fields(pid: int) -> tuple[str, list[str]] | None:
    """A process's name and the fields after it in /proc/<pid>/stat (the state first), None if
    it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # the name in brackets may hold spaces and brackets
    return text[text.index("(") + 1:text.rindex(")")], text[text.rindex(")") + 2:].split()


def _stat(pid: int) -> tuple[int, float] | None:
    """(ppid, CPU seconds) of a process from /proc/<pid>/stat, None if it is gone."""
    got = _stat_fields(pid)
    if got is None:
        return None
    fields = got[1]
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / CLK_TCK


def stopped(pid: int) -> bool:
    """Whether process ``pid`` is stopped (SIGSTOP: state T)."""
    got = _stat_fields(pid)
    return got is not None and got[1][0] == "T"


def _vm(pid: int) -> dict[str, int]:
    """VmHWM and VmRSS in KiB from /proc/<pid>/status (empty if gone)."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(("VmHWM:", "VmRSS:")):
                key, val = line.split(":", 1)
                out[key] = int(val.split()[0])
    except (OSError, ValueError):
        pass
    return out


def node_name(pid: int) -> str | None:
    """fleet_sim, exit_allocator, uav_agent_<i> (``-r __node:=`` or the module), from the cmdline.

    None until the child has exec'd its node (between fork and exec it still shows the
    orchestrator's command line)."""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    for a in args:
        if a.startswith("__node:="):
            return a.split(":=", 1)[1]
    if "--ids" in args and args.index("--ids") + 1 < len(args):      # uav_agent.group
        return f"uav_agents_{args[args.index('--ids') + 1]}"
    if "-m" in args and args.index("-m") + 1 < len(args):
        module = args[args.index("-m") + 1]
        # before exec a child still shows the orchestrator's own command line
        return None if module.startswith("fleet_launch") else module.split(".")[0]
    return None


def child_pid(orchestrator: int, name: str) -> int | None:
    """The pid of the orchestrator's child that runs node ``name`` (node_name), None if none does."""
    return next((kid for kid in children_of(orchestrator) if node_name(kid) == name), None)


def children_of(pid: int) -> list[int]:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and st[0] == pid:
                kids.append(int(entry))
    return kids


def run_fleet_measured(p, out_dir: Path, domain: int, extra: tuple[str, ...] = (), env_extra: dict | None = None) -> dict:
    """run_fleet.py as a subprocess, timed, its children's peak memory and CPU polled;
    ``env_extra``: variables set for it and its nodes (``FLEET_KERNEL``)."""
    cmd = [sys.executable, "-m", "fleet_launch.run_fleet", "--n", str(p.n_vehicles),
           "--duration", repr(p.duration_s), "--seed", str(p.seed), "--config", p.config,
           "--exits", str(p.n_exits), "--set", f"field_size_m={p.field_size_m!r}",
           "--quiet", "--out", str(out_dir), *extra]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), **(env_extra or {}))
    nodes: dict[int, dict] = {}
    log = open(out_dir.parent / f"{out_dir.name}_run_fleet.out", "w")
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env,
                            cwd=str(ROOT))
    orchestrator = {}
    try:
        while proc.poll() is None:
            for kid in children_of(proc.pid):
                rec = nodes.setdefault(kid, {"name": None})
                if rec["name"] is None:
                    rec["name"] = node_name(kid)
                    got = _stat_fields(kid)
                    rec["program"] = got[0] if got is not None else rec.get("program")
                vm, st = _vm(kid), _stat(kid)
                if "VmHWM" in vm:
                    rec["peak_rss_mib"] = vm["VmHWM"] / 1024.0
                if st is not None:
                    rec["cpu_s"] = st[1]
            vm = _vm(proc.pid)
            if "VmHWM" in vm:
                orchestrator["peak_rss_mib"] = vm["VmHWM"] / 1024.0
            time.sleep(POLL_S)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        log.close()
    total = time.monotonic() - t0
    # a child that is no node (seen: a 4 MiB one with no CPU time) is named by its program
    per_node = {r["name"] or f"pid {pid} ({r.get('program') or '?'})":
                {k: v for k, v in r.items() if k not in ("name", "program")} for pid, r in sorted(nodes.items())}
    return {"exit_code": proc.returncode, "subprocess_wall_s": total, "nodes": per_node,
            "orchestrator_peak_rss_mib": orchestrator.get("peak_rss_mib")}
