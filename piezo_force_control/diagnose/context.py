"""The state of one diagnosis step: recording, current model, its residual, derived signals.

:class:`DiagnosisContext` is what every candidate effect sees: the measured outputs, the
current model's noise-free prediction (the baseline, or the baseline with the effects
accepted so far), the residual, the estimation/held-out split and the operating-regime
signals (direction of motion, time since the last voltage step, contact). It scores any
prediction the same way (:meth:`evaluate`): a constant sensor offset per signal is fitted
on the estimation part, the residual is weighted per signal by its noise level, and the
held-out part gives the NRMSE fit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np
from scipy import signal as sps
from scipy.optimize import lsq_linear

from ..metrics import nrmse_fit
from .metrics import fit_gain_standard_error, noise_std, split_masks, welch_nperseg
from ..recording import Recording
from .replay import Prediction, Replay

#: a signal is compared only if the model or the recording moves it this many noise stds
MIN_SIGNAL_SNR = 8.0
#: model error below this share of a signal's spread counts as noise in the weights
WEIGHT_FLOOR = 0.003


@dataclass
class Evaluation:
    """How well a prediction matches the recording.

    ``sse_est``/``sse_val`` are noise-weighted residual energies (sum of squared
    residual / signal scale) on the estimation and held-out parts; ``fit_*`` the NRMSE
    fit (%) per signal; ``offsets`` the sensor offsets fitted on the estimation part.
    """

    offsets: dict[str, float]
    sse_est: float
    sse_val: float
    fit_val: dict[str, float]
    fit_est: dict[str, float]
    fit_all: dict[str, float]
    #: per signal, the held-out residual energy (unweighted, offset as fitted)
    sse_val_raw: dict[str, float] = field(default_factory=dict)


@dataclass
class Regimes:
    """Operating-regime signals on the recording's grid."""

    direction: np.ndarray        #: +1 rising voltage, -1 falling, 0 holding
    last_direction: np.ndarray   #: direction of the last voltage change (+1/-1, 0 before)
    time_since_step: np.ndarray  #: s since the last voltage step (inf before the first)
    step_index: np.ndarray       #: sample indexes of the voltage steps
    step_size: np.ndarray        #: V, signed
    in_contact: np.ndarray       #: bool, the model's contact state
    level: np.ndarray            #: the primary output of the model (its unit)


class DiagnosisContext:
    """One diagnosis step (see module docstring).

    Parameters
    ----------
    recording : Recording
    replay : Replay
    accepted : mapping
        Parameter changes of the effects accepted so far (the current model).
    blocks : int
        Number of interleaved estimation/held-out blocks.
    signals, scales, noise : optional
        Fixed from the first step so that later steps score on the same scale.
    """

    def __init__(self, recording: Recording, replay: Replay,
                 accepted: Mapping[str, Any] | None = None, blocks: int = 16,
                 signals: list[str] | None = None, scales: dict[str, float] | None = None,
                 noise: dict[str, float] | None = None,
                 prediction: Prediction | None = None):
        self.recording = recording
        self.replay = replay
        self.accepted = dict(accepted or {})
        self.blocks = blocks
        self.n = len(recording)
        self.fs = recording.sample_rate
        self.T = recording.period
        self.t = recording.t                       # s, as in the recording
        self.u = recording.voltage
        self.est, self.val = split_masks(self.n, blocks)
        self.prediction = prediction if prediction is not None else replay.run(self.accepted)
        self.simulations = 1
        raw = {k: v - self.prediction.outputs[k] for k, v in recording.outputs.items()}
        if noise is None:
            noise = {k: noise_std(r, self.fs) for k, r in raw.items()}
        self.noise = dict(noise)
        if signals is None:
            signals = self._choose_signals(raw)
        self.signals = list(signals)
        if scales is None:
            scales = {}
            for k in self.signals:
                spread = float(np.std(recording.outputs[k]))
                scales[k] = math.sqrt(self.noise[k] ** 2 + (WEIGHT_FLOOR * spread) ** 2)
        self.scales = dict(scales)
        self.y = {k: recording.outputs[k] for k in self.signals}
        self.baseline = self.evaluate(self.prediction.outputs)
        self.residual = {k: self.y[k] - self.prediction.outputs[k] - self.baseline.offsets[k]
                         for k in self.signals}

    # ------------------------------------------------------------------ signals
    def _choose_signals(self, raw: dict[str, np.ndarray]) -> list[str]:
        """Outputs worth comparing: the model or the recording moves them well above the
        noise (a force sensor with no object in contact only records noise)."""
        chosen = []
        for name, y in self.recording.outputs.items():
            sigma = max(self.noise[name], 1e-300)
            model_spread = float(np.std(self.prediction.outputs[name]))
            rec_spread = float(np.std(y))
            if max(model_spread, rec_spread) > MIN_SIGNAL_SNR * sigma:
                chosen.append(name)
        if not chosen:
            best = max(self.recording.outputs,
                       key=lambda k: np.std(self.recording.outputs[k]) / max(self.noise[k],
                                                                            1e-300))
            chosen = [best]
        return chosen

    @property
    def primary(self) -> str:
        """The output compared first: force when the model has contact, else deflection."""
        if 'force' in self.signals and np.any(self.prediction.in_contact):
            return 'force'
        return self.signals[0] if 'deflection' not in self.signals else 'deflection'

    # ------------------------------------------------------------------ scoring
    def simulate(self, changes: Mapping[str, Any] | None = None) -> Prediction:
        """The current model (accepted effects) with ``changes``, replayed."""
        merged = dict(self.accepted)
        merged.update(changes or {})
        self.simulations += 1
        return self.replay.run(merged)

    def evaluate(self, outputs: Mapping[str, np.ndarray]) -> Evaluation:
        """Score predicted ``outputs`` (see class docstring)."""
        offsets, fit_val, fit_est, fit_all, sse_val_raw = {}, {}, {}, {}, {}
        sse_est = sse_val = 0.0
        for k in self.signals:
            y, p = self.y[k], outputs[k]
            diff = y - p
            off = float(np.mean(diff[self.est]))
            r = (diff - off) / self.scales[k]
            sse_est += float(np.dot(r[self.est], r[self.est]))
            sse_val += float(np.dot(r[self.val], r[self.val]))
            offsets[k] = off
            rv = (diff - off)[self.val]
            sse_val_raw[k] = float(np.dot(rv, rv))
            fit_val[k] = nrmse_fit(y[self.val], p[self.val] + off)
            fit_est[k] = nrmse_fit(y[self.est], p[self.est] + off)
            fit_all[k] = nrmse_fit(y, p + off)
        return Evaluation(offsets, sse_est, sse_val, fit_val, fit_est, fit_all, sse_val_raw)

    def fit_gain_se(self, outputs: Mapping[str, np.ndarray], evaluation: Evaluation) -> float:
        """Standard error (points) that the sensor noise gives the mean held-out fit gain
        of predicted ``outputs`` (scored as ``evaluation``) over the current model."""
        se2 = 0.0
        for k in self.signals:
            change = (outputs[k] - self.prediction.outputs[k])[self.val]
            change = change - change.mean()
            yv = self.y[k][self.val]
            se2 += fit_gain_standard_error(change, self.noise[k], evaluation.sse_val_raw[k],
                                           float(np.dot(yv - yv.mean(), yv - yv.mean()))) ** 2
        return math.sqrt(se2) / max(len(self.signals), 1)

    @cached_property
    def est_index(self) -> np.ndarray:
        """Estimation samples used by surrogate searches (strided to <= 60k)."""
        idx = np.flatnonzero(self.est)
        return idx[::max(1, idx.size // 60_000)]

    @cached_property
    def _baseline_at(self) -> float:
        return self.sse_at({k: self.prediction.outputs[k][self.est_index]
                            for k in self.signals})

    def sse_at(self, outputs_at: Mapping[str, np.ndarray],
               index: np.ndarray | None = None) -> float:
        """Weighted residual energy of predictions given at ``index`` (default
        :attr:`est_index`), offsets fitted: the cheap score of surrogate searches."""
        idx = self.est_index if index is None else index
        total = 0.0
        for k in self.signals:
            d = self.y[k][idx] - outputs_at[k]
            d = (d - d.mean()) / self.scales[k]
            total += float(np.dot(d, d))
        return total

    def share_at(self, outputs_at: Mapping[str, np.ndarray]) -> float:
        """Share of the current residual energy (on :attr:`est_index`) that surrogate
        predictions at :attr:`est_index` remove."""
        base = self._baseline_at
        return float(max(0.0, 1.0 - self.sse_at(outputs_at) / base)) if base > 0 else 0.0

    def stride(self, limit: int = 120_000) -> int:
        """Subsampling of the estimation samples for least-squares fits."""
        return max(1, int(np.count_nonzero(self.est) * len(self.signals) // limit))

    def est_residual_vector(self, outputs: Mapping[str, np.ndarray],
                            stride: int = 1) -> np.ndarray:
        """Weighted estimation residual (offset fitted), all signals stacked."""
        parts = []
        for k in self.signals:
            d = (self.y[k] - outputs[k])[self.est][::stride]
            parts.append((d - d.mean()) / self.scales[k])
        return np.concatenate(parts)

    @cached_property
    def noise_energy(self) -> tuple[float, float]:
        """Expected weighted residual energy of the noise alone (est, held-out)."""
        ne = nv = 0.0
        n_est = int(np.count_nonzero(self.est))
        n_val = self.n - n_est
        for k in self.signals:
            w = (self.noise[k] / self.scales[k]) ** 2
            ne += w * n_est
            nv += w * n_val
        return ne, nv

    def excess_val(self, evaluation: Evaluation | None = None) -> float:
        """Held-out residual energy above the noise floor (>= a tiny positive)."""
        ev = evaluation or self.baseline
        return max(ev.sse_val - self.noise_energy[1], 1e-9 * ev.sse_val + 1e-300)

    def explained(self, outputs: Mapping[str, np.ndarray]) -> float:
        """Share of the current estimation residual energy that full-length surrogate
        ``outputs`` remove (scored on :attr:`est_index`)."""
        return self.share_at({k: outputs[k][self.est_index] for k in self.signals})

    # ------------------------------------------------------------------ linear fits
    def linear_fit(self, columns: Mapping[str, np.ndarray], est_only: bool = True,
                   lower: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Least squares of the current residual on regressors, per-signal offsets free.

        ``columns[signal]`` is an (n, m) array (same m for every signal; a signal that is
        missing gets zeros); ``lower``, optional, the m coefficients' lower bounds (a
        physical sign). Returns the m coefficients and the share of the weighted
        estimation residual energy they explain.
        """
        idx = self.est_index if est_only else np.arange(0, self.n, max(1, self.n // 60_000))
        m = None
        for c in columns.values():
            m = np.atleast_2d(np.asarray(c).T).T.shape[1]
            break
        if m is None:
            return np.zeros(0), 0.0
        rows, rhs = [], []
        ns = len(self.signals)
        for i, k in enumerate(self.signals):
            r = self.residual[k][idx] / self.scales[k]
            c = columns.get(k)
            c = (np.zeros((r.size, m)) if c is None
                 else np.asarray(c).reshape(self.n, m)[idx] / self.scales[k])
            off = np.zeros((r.size, ns))
            off[:, i] = 1.0 / self.scales[k]
            rows.append(np.hstack([c, off]))
            rhs.append(r)
        a = np.vstack(rows)
        b = np.concatenate(rhs)
        if lower is None:
            coef, *_ = np.linalg.lstsq(a, b, rcond=None)
        else:
            lo = np.concatenate([np.asarray(lower, float), np.full(ns, -np.inf)])
            col = np.linalg.norm(a, axis=0)
            col[col == 0] = 1.0
            coef = lsq_linear(a / col, b, bounds=(lo * col, np.inf)).x / col
        # the share of the residual energy (offsets fitted in both)
        a0 = a[:, m:]
        c0, *_ = np.linalg.lstsq(a0, b, rcond=None)
        e0 = b - a0 @ c0
        e1 = b - a @ coef
        s0 = float(np.dot(e0, e0))
        s1 = float(np.dot(e1, e1))
        return coef[:m], (max(0.0, 1.0 - s1 / s0) if s0 > 0 else 0.0)

    @cached_property
    def _cv_folds(self) -> tuple[np.ndarray, np.ndarray]:
        """Two folds of the estimation blocks (alternate ones), as masks over
        :attr:`est_index`."""
        block = (self.est_index * self.blocks) // self.n
        fold_a = (block // 2) % 2 == 0
        return fold_a, ~fold_a

    def linear_fit_cv(self, columns: Mapping[str, np.ndarray]) -> float:
        """Cross-validated share of the estimation residual that regressors explain:
        fitted on one half of the estimation blocks, scored on the other, both ways (the
        held-out part is not touched). Picks shapes that generalize, where a sharp
        resonance could fit one set of blocks and miss the next."""
        idx = self.est_index
        fold_a, fold_b = self._cv_folds
        rows, rhs = [], []
        ns = len(self.signals)
        m = None
        for i, k in enumerate(self.signals):
            r = self.residual[k][idx] / self.scales[k]
            c = np.asarray(columns[k])
            m = c.reshape(self.n, -1).shape[1]
            c = c.reshape(self.n, m)[idx] / self.scales[k]
            off = np.zeros((r.size, ns))
            off[:, i] = 1.0 / self.scales[k]
            rows.append(np.hstack([c, off]))
            rhs.append(r)
        a = np.vstack(rows)
        b = np.concatenate(rhs)
        fa = np.tile(fold_a, ns)
        fb = np.tile(fold_b, ns)
        s0 = s1 = 0.0
        for train, test in ((fa, fb), (fb, fa)):
            coef, *_ = np.linalg.lstsq(a[train], b[train], rcond=None)
            c0, *_ = np.linalg.lstsq(a[train][:, m:], b[train], rcond=None)
            e1 = b[test] - a[test] @ coef
            e0 = b[test] - a[test][:, m:] @ c0
            s1 += float(e1 @ e1)
            s0 += float(e0 @ e0)
        return max(0.0, 1.0 - s1 / s0) if s0 > 0 else 0.0

    # ------------------------------------------------------------------ regimes
    @cached_property
    def regimes(self) -> Regimes:
        u = self.u
        span = max(float(np.ptp(u)), 1e-12)
        # direction from a 2 ms (at least 3 samples) central difference
        h = max(1, int(round(0.002 * self.fs)))
        du = np.empty_like(u)
        du[h:-h] = u[2 * h:] - u[:-2 * h]
        du[:h] = du[h]
        du[-h:] = du[-h - 1]
        thr = 1e-3 * span
        direction = np.where(du > thr, 1, np.where(du < -thr, -1, 0)).astype(np.int8)
        # a voltage step: a jump of over 2 % of the range in one sample, after which the
        # voltage holds (within 1 % of the range for 5 ms), as a user's step command does
        jumps = np.diff(u, prepend=u[0])
        step_thr = max(0.02 * span, 1e-9)
        step_index = np.flatnonzero(np.abs(jumps) > step_thr)
        hold = max(2, int(round(0.005 * self.fs)))
        if step_index.size:
            keep = np.concatenate(([True], np.diff(step_index) > max(1, 0.001 * self.fs)))
            step_index = step_index[keep]
            held = [np.ptp(u[i:i + hold]) <= 0.01 * span if i + hold <= self.n else False
                    for i in step_index]
            step_index = step_index[np.asarray(held, bool)]
        since = np.full(self.n, np.inf)
        if step_index.size:
            last = np.full(self.n, -1)
            last[step_index] = step_index
            last = np.maximum.accumulate(last)
            ok = last >= 0
            since[ok] = (np.arange(self.n)[ok] - last[ok]) * self.T
        sizes = np.array([u[min(i + max(1, int(0.001 * self.fs)), self.n - 1)] - u[max(i - 1, 0)]
                          for i in step_index]) if step_index.size else np.zeros(0)
        moves = np.sign(np.diff(u, prepend=u[0]))
        moves[np.abs(np.diff(u, prepend=u[0])) <= 1e-6 * span] = 0
        idx = np.where(moves != 0, np.arange(self.n), -1)
        idx = np.maximum.accumulate(idx)
        last = np.where(idx >= 0, moves[np.maximum(idx, 0)], 0).astype(np.int8)
        return Regimes(direction=direction, last_direction=last,
                       time_since_step=since, step_index=step_index,
                       step_size=sizes, in_contact=self.prediction.in_contact.copy(),
                       level=self.prediction.outputs[self.primary].copy())

    @cached_property
    def has_fast_content(self) -> bool:
        """True if the model output has power above a fifth of the first resonance."""
        f, pyy = self.output_spectrum(self.primary)
        f1 = self.first_resonance_hz
        total = float(np.sum(pyy[1:]))
        return total > 0 and float(np.sum(pyy[f > 0.2 * f1])) > 1e-4 * total

    @property
    def first_resonance_hz(self) -> float:
        a = float(self.replay.model['dynamics.a'])
        return 1.0 / (2.0 * math.pi * math.sqrt(a))

    # ------------------------------------------------------------------ spectra
    @cached_property
    def nperseg(self) -> int:
        return welch_nperseg(self.n, self.fs)

    def output_spectrum(self, k: str) -> tuple[np.ndarray, np.ndarray]:
        return self._spectra[k]['model']

    @cached_property
    def _spectra(self) -> dict:
        out = {}
        for k in self.signals:
            p = self.prediction.outputs[k] + self.baseline.offsets[k]
            y = self.y[k]
            f, pyy = sps.welch(p, fs=self.fs, nperseg=self.nperseg)
            _, prr = sps.welch(self.residual[k], fs=self.fs, nperseg=self.nperseg)
            _, pxy = sps.csd(p, y, fs=self.fs, nperseg=self.nperseg)
            _, pyy_rec = sps.welch(y, fs=self.fs, nperseg=self.nperseg)
            _, coh_u = sps.coherence(self.u, self.residual[k], fs=self.fs,
                                     nperseg=self.nperseg)
            with np.errstate(divide='ignore', invalid='ignore'):
                g = pxy / pyy
                coh = np.abs(pxy) ** 2 / (pyy * pyy_rec)
            out[k] = {'f': f, 'model': (f, pyy), 'residual': prr, 'transfer': g,
                      'coherence_model': np.nan_to_num(coh), 'coherence_input': coh_u}
        return out

    def spectra(self, k: str) -> dict:
        """Welch spectra for signal ``k``: ``f`` (Hz), ``residual`` PSD, ``transfer``
        (recording / model, complex), ``coherence_model`` (model output vs recording) and
        ``coherence_input`` (voltage vs residual)."""
        return self._spectra[k]
