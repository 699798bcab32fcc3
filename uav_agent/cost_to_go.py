"""Cost-to-go rows for reallocation (paper §5.3) on a double-integrator approximation.

Eq. 10, ``r_ij = min_U sum_{t=t0}^{t0+Hp-1} W_d |p_t - c_j|^2 + W_u |U|^2``, with the vehicle
approximated as a planar double integrator (Richards & How 2007): position p, velocity
(v cos psi, v sin psi), input a = acceleration held for each of the Hc steps, 0 after.
p_t is then linear in the Hc x 2 accelerations, so each row entry is a small bounded linear
least-squares problem, solved exactly with ``scipy.optimize.lsq_linear``; the matrices that
depend only on dt, Hc and Hp are built once.

Constraints translated from eq. 3: each acceleration component is bounded by
``a_max = v_opt omega_max``, the lateral acceleration of the tightest turn at nominal
speed (the box is the polygonal approximation Richards & How use for the norm bound).  The
speed bound is left out: over Hc = 2 steps the speed cannot change by more than 2 a_max dt,
and only an estimate of the cost to go is needed to choose a reasonable assignment.
"""
from __future__ import annotations

import numpy as np

from fleet_core.params import MissionParams


class DoubleIntegratorRows:
    def __init__(self, p: MissionParams, kd: float):
        self.p = p
        hp, hc, dt = p.hp_steps, p.hc_steps, p.dt_s
        self.a_max = p.v_opt * p.omega_max
        self.w_d = p.w_d * kd
        self.w_u = p.w_u / (hc * 2.0 * self.a_max**2)
        # p_t = p0 + v0 t dt + M[t] @ a (per axis), t = 0 .. Hp-1
        t = np.arange(hp)[:, None]
        k = np.arange(hc)[None, :]
        held = np.clip(t - k, 0, None)                    # whole steps each input acted for, minus...
        self.M = np.where(t > k, (held - 0.5) * dt * dt, 0.0)   # (t - k - 1/2) dt^2 for k < t
        self.tdt = np.arange(hp) * dt
        # stacked least squares over both axes: variables [a_x(0..hc-1), a_y(0..hc-1)]
        z = np.zeros_like(self.M)
        A_d = np.block([[self.M, z], [z, self.M]]) * np.sqrt(self.w_d)
        A_u = np.eye(2 * hc) * np.sqrt(self.w_u)
        self.A = np.vstack([A_d, A_u])
        self.bounds = (-self.a_max, self.a_max)

    def row(self, state: np.ndarray, exits: np.ndarray) -> np.ndarray:
        """r_i (n_t,) for a vehicle in ``state`` (x, y, v, psi, omega)."""
        # here, not at the top: only the agents of D and E reallocate, and need scipy
        # (uav_agent.core.needs_scipy)
        from scipy.optimize import lsq_linear

        x, y, v, psi = state[0], state[1], state[2], state[3]
        vx, vy = v * np.cos(psi), v * np.sin(psi)
        hc = self.p.hc_steps
        out = np.empty(len(exits))
        for j, (cx, cy) in enumerate(np.asarray(exits, dtype=float)):
            # residual p_t - c = (p0 + v0 t dt - c) + M a  ->  A a - b with b = -(free part)
            fx = x + vx * self.tdt - cx
            fy = y + vy * self.tdt - cy
            b = np.concatenate([-fx * np.sqrt(self.w_d), -fy * np.sqrt(self.w_d), np.zeros(2 * hc)])
            res = lsq_linear(self.A, b, bounds=self.bounds, method="bvls")
            out[j] = float(np.sum((self.A @ res.x - b) ** 2))
        return out
