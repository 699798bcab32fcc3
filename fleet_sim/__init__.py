"""Lockstep fleet simulator: vehicle dynamics, ground-truth map, mission metrics."""
