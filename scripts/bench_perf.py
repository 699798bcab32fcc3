#!/usr/bin/env python3
"""Speed and scaling benchmark (the ``fleet-bench`` command; code in ``fleet_launch.bench``)."""
import pathlib, sys; sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # noqa: E401,E702  (a clone without pip install)
from fleet_launch.bench import main  # noqa: E402
if __name__ == "__main__":     # not when multiprocessing's spawn imports this file again in a worker
    raise SystemExit(main())
