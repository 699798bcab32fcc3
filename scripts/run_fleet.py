#!/usr/bin/env python3
"""Fly one mission in node processes (the ``fleet-run`` command; code in ``fleet_launch.run_fleet``)."""
import pathlib, sys; sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # noqa: E401,E702  (a clone without pip install)
from fleet_launch.run_fleet import cli  # noqa: E402
if __name__ == "__main__":     # not when multiprocessing's spawn imports this file again in a worker
    cli()
