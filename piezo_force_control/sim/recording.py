"""Write a simulation into a bag with the contract's topics
(:mod:`piezo_force_control.contract`; docs/ARCHITECTURE.md, "Topics").

Topic names are absolute, as `ros2 bag record` stores them; readers resolve
`cantilever/force` to `/cantilever/force` or `/ns/cantilever/force`.
"""
from __future__ import annotations

import os
from typing import Mapping

import numpy as np

from .. import contract
from ..bag.writer import BagWriter
from ..physics import SimResult


def write_simulation_bag(path: str | os.PathLike, result: SimResult, voltage_command: np.ndarray,
                         extra_float64: Mapping[str, np.ndarray] | None = None,
                         frame_id: str = 'force_cantilever_tip') -> None:
    """Write ``result`` as a rosbag2 directory: the voltage commanded at each t_k, the
    force (WrenchStamped, stamp = t_k) and deflection measured at t_k, and /clock.

    ``extra_float64`` adds Float64 series on the same time axis (e.g. force/reference).
    """
    t = result.t
    with BagWriter(path) as bag:
        bag.write_clock_series(t)
        bag.write_float64_series(contract.absolute(contract.VOLTAGE), t,
                                 np.asarray(voltage_command, dtype=float))
        bag.write_wrench_force_series(contract.absolute(contract.FORCE), t, result.force,
                                      frame_id=frame_id)
        bag.write_float64_series(contract.absolute(contract.DEFLECTION), t,
                                 result.deflection)
        for topic, values in (extra_float64 or {}).items():
            bag.write_float64_series(topic, t, np.asarray(values, dtype=float))
