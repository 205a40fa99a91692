"""Mismatch diagnosis: why a simulation does not match a recording (no rclpy).

Replays a recording's voltage through the simulator, locates where the outputs differ
(time windows, frequency bands, operating regimes), names the physical effect the model
left out from a library of candidate blocks (:mod:`.candidates`), fits the simulator
with that block switched on, shows the held-out fit improve, and repeats while a block
pays for itself. ``piezo-force diagnose`` is the command line; :mod:`.suite` the seeded
proof suite.

    from piezo_force_control.diagnose import diagnose
    from piezo_force_control.recording import load_recording
    result = diagnose(load_recording('run1'), model_params)
    result.to_json()      # fit_before, fit_after, mismatch_windows, findings, verdict
"""
from .candidate import CandidateEffect, CandidateFit, Evidence
from .candidates import CANDIDATES, VOCABULARY
from .context import DiagnosisContext, Evaluation
from .engine import MIN_GAIN, CandidateResult, Diagnosis, Finding, diagnose
from .metrics import residual_tests
from .replay import Prediction, Replay, require_diagnosable

__all__ = ['CANDIDATES', 'MIN_GAIN', 'VOCABULARY', 'CandidateEffect', 'CandidateFit',
           'CandidateResult', 'Diagnosis', 'DiagnosisContext', 'Evaluation', 'Evidence',
           'Finding', 'Prediction', 'Replay', 'diagnose', 'require_diagnosable',
           'residual_tests']
