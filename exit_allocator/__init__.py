"""Central exit allocator: Hungarian assignment of vehicles to exits (paper §5.2)."""
