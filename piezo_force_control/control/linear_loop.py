"""A linear sampled plant and a per-sample closed loop with the runtime controller.

For tests and benchmarks of :class:`~.runtime.ForceController` without the nonlinear
simulator: :class:`LinearPlant` is the exact ZOH discretization of a linear voltage →
force model (Eq. 6 or Eq. 18) with the project's sampling convention (y_k is measured
before u_k is applied), and :func:`run_loop` drives ``ctrl.step(y, r)`` once per sample,
exactly as the simulator and the node do.
"""
from __future__ import annotations

from typing import Callable

import control as ct
import numpy as np

__all__ = ['LinearPlant', 'run_loop']


class LinearPlant:
    """ZOH-sampled linear plant: ``measure()`` gives y_k, ``step(u)`` holds u over T."""

    def __init__(self, H: ct.LTI, sample_period: float):
        from .discretize import sampled_plant
        sys = sampled_plant(H, 1.0 / sample_period)   # y_k before u_k, strictly proper
        self.A = np.asarray(sys.A, float)
        self.B = np.asarray(sys.B, float).reshape(-1)
        self.C = np.asarray(sys.C, float).reshape(-1)
        self.D = float(np.asarray(sys.D).reshape(-1)[0])
        self.sample_period = float(sample_period)
        self.x = np.zeros(self.A.shape[0])
        self.time = 0.0

    def measure(self) -> float:
        """Force at t_k (N), before u_k acts (the model is strictly proper)."""
        return float(self.C @ self.x)

    def step(self, voltage: float, disturbance: float = 0.0) -> None:
        """Hold ``voltage`` (+ an input disturbance, V) over one sample period."""
        self.x = self.A @ self.x + self.B * (voltage + disturbance)
        self.time += self.sample_period

    def settle_at(self, voltage: float) -> None:
        """Put the plant in steady state for a constant voltage."""
        n = self.A.shape[0]
        self.x = np.linalg.solve(np.eye(n) - self.A, self.B * voltage)


def run_loop(ctrl, plant: LinearPlant, reference: np.ndarray,
             disturbance: np.ndarray | None = None,
             on_sample: Callable[[int], None] | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop over ``len(reference)`` samples.

    Returns
    -------
    (t, force, voltage) : ndarrays
        Sample times (s), measured force y_k (N), applied voltage u_k (V).
    """
    reference = np.asarray(reference, float)
    n = reference.size
    y = np.empty(n)
    u = np.empty(n)
    t = np.empty(n)
    dist = np.zeros(n) if disturbance is None else np.asarray(disturbance, float)
    for k in range(n):
        if on_sample is not None:
            on_sample(k)
        t[k] = plant.time
        y[k] = plant.measure()
        u[k] = ctrl.step(y[k], reference[k])
        plant.step(u[k], dist[k])
    return t, y, u
