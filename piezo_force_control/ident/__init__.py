"""Identification of the cantilever's parameters from recordings (Section III; no rclpy).

One estimator per module, each returning :class:`Estimate` values (value, 1-sigma
uncertainty, or None with the reason):

- :mod:`.piezo_gain` alpha_o, alpha_e from a slow-sine loop (quadrilateral, Eq. 9-10);
- :mod:`.elastic_gain` sp from the weight test;
- :mod:`.dynamics_step` D(s) from a step (nonlinear least squares, Jacobian CIs);
  :mod:`.dynamics_frf` D(s) from a broadband excitation;
- :mod:`.simulator_fit` the simulator's Bouc-Wen, creep and delay blocks, by simulation.

:mod:`.segments` finds the experiments in a :class:`~piezo_force_control.recording.Recording`,
:mod:`.identify` runs everything (:func:`identify_recording`), :mod:`.table` reads DAQ
tables.
"""
from .identify import Identification, identify_recording
from .quadrilateral import QuadrilateralFit, quadrilateral_slopes, split_branches
from .result import Estimate

__all__ = ['Estimate', 'Identification', 'QuadrilateralFit', 'identify_recording',
           'quadrilateral_slopes', 'split_branches']
