"""Per-UAV MPC agent: cost terms (eq. 5-9), dynamic weighting (Alg. 1), optimiser, node."""
