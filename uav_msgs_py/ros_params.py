"""Declaring the mission parameters on a node, with units and ranges as descriptors."""
from __future__ import annotations

from dataclasses import fields

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from fleet_core.params import MissionParams, all_specs


def descriptor(name: str) -> ParameterDescriptor:
    s = all_specs()[name]
    text = s.description + (f" [{s.unit}]" if s.unit else "")
    if s.choices:
        text += f" (one of {', '.join(s.choices)})"
    d = ParameterDescriptor(name=name, description=text, read_only=True)
    if s.kind is float and s.min is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(s.min), to_value=float(s.max), step=0.0)]
    elif s.kind is int and s.min is not None:
        d.integer_range = [IntegerRange(from_value=int(s.min), to_value=int(s.max), step=1)]
    return d


def declare_mission_params(node: Node) -> MissionParams:
    """Declare every mission parameter on ``node`` and return them as MissionParams.

    All nodes declare the same set so that one parameter file serves the whole fleet.
    rclpy enforces the ranges; MissionParams checks the relations between parameters and
    raises ValueError naming the offending values.
    """
    # one call for all: one /parameter_events message per node instead of one per parameter
    declared = node.declare_parameters("", [(f.name, f.default, descriptor(f.name)) for f in fields(MissionParams)])
    return MissionParams(**{prm.name: prm.value for prm in declared})
