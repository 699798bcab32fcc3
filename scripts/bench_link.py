#!/usr/bin/env python3
"""The fleet on a lossy, cut or stalled link between two hosts (the ``fleet-bench-link`` command; code in ``fleet_launch.link_bench``)."""
import pathlib, sys; sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # noqa: E401,E702  (a clone without pip install)
from fleet_launch.link_bench import main  # noqa: E402
if __name__ == "__main__":     # not when multiprocessing's spawn imports this file again in a worker
    raise SystemExit(main())
