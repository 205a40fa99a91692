"""Mismatch diagnosis: why a simulation does not match a recording (no rclpy).

Replays a recording's voltage through the simulator, locates where the outputs differ
(time windows, frequency bands, operating regimes), names the physical effect the model
left out from a library of candidate blocks (:mod:`.candidates`), fits the simulator
with that block switched on, shows the held-out fit improve, and repeats while a block
pays for itself. ``piezo-force diagnose`` is the command line; :mod:`.suite` the seeded
proof suite.

    from piezo_force_control.diagnose import diagnose, load_recording
    result = diagnose(load_recording('run1'), model_params)
    result.to_json()      # fit_before, fit_after, mismatch_windows, findings, verdict
"""
from .candidate import CandidateEffect, CandidateFit, Evidence
from .candidates import CANDIDATES, VOCABULARY
from .context import DiagnosisContext, Evaluation
from .engine import MIN_GAIN, CandidateResult, Diagnosis, Finding, diagnose
from .metrics import nrmse_fit, residual_tests
from .recording import Recording, load_recording
from .replay import Prediction, Replay

__all__ = ['CANDIDATES', 'MIN_GAIN', 'VOCABULARY', 'CandidateEffect', 'CandidateFit',
           'CandidateResult', 'Diagnosis', 'DiagnosisContext', 'Evaluation', 'Evidence',
           'Finding', 'Prediction', 'Recording', 'Replay', 'diagnose', 'load_recording',
           'nrmse_fit', 'residual_tests']
