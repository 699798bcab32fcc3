"""A mission's parameters from the command line: defaults, a ROS 2 parameter file, ``--set``
and the flags; what each node is told; which nodes this host starts (``--only``)."""
from __future__ import annotations

from pathlib import Path

from fleet_core.params import MissionParams, all_specs, parse_overrides, preset, unknown


def parse_only(text: str | None, n: int) -> tuple[bool, bool, list[int]]:
    """(simulator?, allocator?, agent ids) this host starts; everything without --only."""
    if text is None:
        return True, True, list(range(n))
    sim = alloc = False
    agents: set[int] = set()
    for token in filter(None, (t.strip() for t in text.split(","))):
        if token == "sim":
            sim = True
        elif token == "allocator":
            alloc = True
        elif token == "agents":
            agents.update(range(n))
        elif token.startswith("agent="):
            lo, _, hi = token[6:].partition("-")
            try:
                ids = range(int(lo), int(hi or lo) + 1)
            except ValueError:
                raise ValueError(f"--only {token!r}: expected agent=I or agent=I-J") from None
            if not ids or ids.start < 0 or ids.stop > n:
                raise ValueError(f"--only {token!r}: agents are numbered 0..{n - 1}")
            agents.update(ids)
        else:
            raise ValueError(f"--only {token!r}: expected sim, allocator, agents, agent=I or agent=I-J")
    if not (sim or alloc or agents):
        raise ValueError("--only names no node")
    return sim, alloc, sorted(agents)


def read_params_file(path: str) -> dict:
    """The mission parameters of a ROS 2 parameter file's ``/**`` section, checked."""
    import yaml
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"params file {path!r}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"params file {path!r} is not YAML: {str(exc).splitlines()[0]}") from None
    section = (doc or {}).get("/**", {}) if isinstance(doc, dict) else None
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters", {}), dict):
        raise ValueError(f"params file {path!r}: expected '/**: ros__parameters: {{name: value}}'")
    out = {}
    for name, value in section.get("ros__parameters", {}).items():
        if name in ("out_dir", "vehicle_id", "use_sim_time"):
            continue                      # set per node by the orchestrator
        s = all_specs().get(name)
        if s is None:
            raise ValueError(f"params file {path!r}: {unknown(name)}")
        out[name] = s.check(value)
    return out


def build_params(a) -> dict:
    """Mission parameters from defaults, then --preset, then --params-file, then --set and the flags.

    Returns the values that differ from the defaults' source (the file and the command
    line), which are what the nodes must be told on top of the file; ``MissionParams(**it)``
    is the mission."""
    values = preset(getattr(a, "preset", None))
    values.update(read_params_file(a.params_file) if a.params_file else {})
    values.update(parse_overrides(a.set))
    for flag, name in (("n", "n_vehicles"), ("seed", "seed"), ("duration", "duration_s"),
                       ("config", "config"), ("scenario", "scenario"), ("exits", "n_exits"),
                       ("capacity", "exit_capacity"), ("realloc_period", "realloc_period_s")):
        v = getattr(a, flag)
        if v is not None:
            values[name] = all_specs()[name].check(v)
    if a.realtime:
        values["realtime"] = True
    MissionParams(**values)               # every relation between them checked here
    return values


def ros_value(v) -> str:
    """A value as rcl parses ``-p name:=value`` (YAML), keeping the declared type."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return "'" + v.replace("'", "''") + "'"     # YAML: '' is empty, '2' stays a string
    return str(v)


def ros_args(p: MissionParams, params_file: str | None, extra: dict) -> list[str]:
    """Every node gets the parameter file (if any) and then every mission value explicitly,
    so all agree with the orchestrator's view even where a file has node-specific sections."""
    out = ["--ros-args"]
    if params_file:
        out += ["--params-file", str(Path(params_file).resolve())]
    for k, v in {**p.to_dict(), **extra}.items():
        out += ["-p", f"{k}:={ros_value(v)}"]
    return out
