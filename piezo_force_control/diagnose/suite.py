"""The proof suite: seeded recordings in which one effect (or two) is concealed.

Each case is a recording a user would make (voltage steps, a slow sine, a multisine or a
chirp; the tip free or pushing a micro-object) simulated by a *true* plant that has one or
two effects the *model* lacks, under sensor noise and under the effects the model does
have (Bouc-Wen hysteresis and creep on, as identified from the paper). The concealed
effect is small: its strength is set by bisection so that it changes the primary output
(force in contact, deflection when free) by a drawn 2-5 % of that output's RMS. Clean
cases have no concealed effect. Everything follows from ``(seed, case index)``.

A concealed ``hysteresis`` (``creep``) means a model identified without it: the model has
that block off and its piezo gain ``dp`` is the least-squares best for the recording, as
an identification without the block would give.

Identifiability, stated rather than hidden: with a single output, a first-order amplifier
bandwidth and a first-order sensor filter are the same linear filter of a rate-independent
plant, so the suite conceals the amplifier's bandwidth and the sensor's filter only where
force and deflection are both measured (in contact); free-tip cases conceal slew rate or
saturation (amplifier) and offset drift (sensor). A concealed second mode lies inside the
band the excitation covers (up to 2.8 kHz for the 3 kHz multisine and chirp). A one-sample
delay changes a multisine or chirp through the lightly damped resonance by 35-60 % of its
RMS, so delays are concealed in step recordings (2-5 % there). Each effect must show in
both the estimation and the held-out part and not be a single event.

Run ``python -m piezo_force_control.diagnose.suite --out DIR`` to write every case as a
bag, its model params file and the truth (JSON).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..physics import CantileverPlant
from ..recording import Recording
from .replay import NOISE_FREE

SAMPLE_RATE = 10_000.0
EFFECTS = ('hysteresis', 'creep', 'object_dynamics', 'second_mode', 'delay', 'amplifier',
           'thermal_drift', 'sensor_dynamics', 'contact_nonlinearity')
#: excitations each effect can be seen in (a user would record these)
COMPATIBLE = {
    'hysteresis': ('steps', 'sine', 'multisine'),
    'creep': ('steps', 'sine'),
    'object_dynamics': ('steps', 'sine', 'multisine', 'chirp'),
    'second_mode': ('steps', 'multisine', 'chirp'),
    'delay': ('steps',),
    'amplifier': ('steps', 'sine', 'multisine', 'chirp'),
    'thermal_drift': ('steps', 'sine', 'multisine', 'chirp'),
    'sensor_dynamics': ('steps', 'sine', 'multisine', 'chirp'),
    'contact_nonlinearity': ('steps', 'sine', 'multisine'),
}
CONTACT_ONLY = ('object_dynamics', 'contact_nonlinearity')
SIZE_RANGE = (0.02, 0.05)
NO_FILTER_HZ = 1.0e9


@dataclass
class CaseSpec:
    """What one case is: concealed effects (empty: clean), excitation, contact mode."""

    index: int
    effects: tuple[str, ...]
    excitation: str
    mode: str                      # 'free' or 'contact'
    seed: int = 0

    @property
    def label(self) -> str:
        return '+'.join(self.effects) if self.effects else 'clean'


@dataclass
class Case:
    """A generated case: the recording, the model to diagnose and the truth."""

    spec: CaseSpec
    recording: Recording
    model: dict[str, Any]
    truth: dict[str, Any]
    sizes: dict[str, float] = field(default_factory=dict)
    variants: dict[str, str] = field(default_factory=dict)
    noise_relative: float = 0.0

    def describe(self) -> str:
        sizes = ', '.join(f'{k} {100 * v:.1f} % ({self.variants.get(k, "")})'
                          for k, v in self.sizes.items())
        return (f'case {self.spec.index}: {self.spec.label} in {self.spec.excitation}, '
                f'{self.spec.mode} [{self.model.get("object.preset")}], noise '
                f'{100 * self.noise_relative:.2f} % of RMS' + (f'; {sizes}' if sizes else ''))


# ---------------------------------------------------------------- excitations
def _ramp_in(n_ramp: int, n: int) -> np.ndarray:
    w = np.ones(n)
    k = min(n_ramp, n)
    w[:k] = 0.5 - 0.5 * np.cos(np.pi * np.arange(k) / k)
    return w


def excitation(kind: str, mode: str, rng: np.random.Generator,
               fs: float = SAMPLE_RATE) -> np.ndarray:
    """A voltage signal (V) of the given kind, starting at rest at 0 V.

    ``steps``: a staircase of random levels held 0.3-1.5 s (6-10 s);
    ``sine``: 2-3 periods at 0.25-1 Hz (raised cosine 0..A in contact so the tip keeps
    pushing; +-A when free); ``multisine``: random-phase lines 1 Hz-3 kHz (2.5-4 s);
    ``chirp``: logarithmic 2 Hz-3 kHz-2 Hz sweep up and down (3-4 s). In contact the fast
    ones ride on a positive offset ramped in over 0.2 s.
    """
    contact = mode == 'contact'
    if kind == 'steps':
        duration = rng.uniform(6.0, 10.0)
        n = int(duration * fs)
        u = np.zeros(n)
        i = int(0.2 * fs)
        lo, hi = (0.0, 60.0) if contact else (-50.0, 60.0)
        if contact and rng.random() < 0.3:
            lo = -20.0                     # some steps lose contact
        while i < n:
            hold = int(rng.uniform(0.3, 1.5) * fs)
            u[i:i + hold] = rng.uniform(lo, hi)
            i += hold
        return u
    if kind == 'sine':
        f = rng.uniform(0.25, 1.0)
        periods = rng.integers(2, 4)
        n = int(periods / f * fs)
        t = np.arange(n) / fs
        amp = rng.uniform(30.0, 55.0)
        if contact:
            return amp * (0.5 - 0.5 * np.cos(2 * np.pi * f * t))
        return amp * np.sin(2 * np.pi * f * t)
    if kind == 'multisine':
        duration = rng.uniform(2.5, 4.0)
        n = int(duration * fs)
        t = np.arange(n) / fs
        freqs = np.unique(np.round(np.geomspace(1.0, 3000.0, 60) * duration) / duration)
        freqs = freqs[freqs > 0]
        phases = rng.uniform(0, 2 * np.pi, freqs.size)
        x = np.zeros(n)
        for fk, ph in zip(freqs, phases):
            x += np.sin(2 * np.pi * fk * t + ph)
        x *= rng.uniform(8.0, 15.0) / np.std(x)
        w = _ramp_in(int(0.2 * fs), n)
        # in contact the tip keeps pushing (an impact after a loss of contact would
        # make the force hinge on the exact instant of the impact)
        offset = max(rng.uniform(25.0, 35.0), 3.0 - float(np.min(x))) if contact else 0.0
        return w * (offset + x)
    if kind == 'chirp':
        # logarithmic sweep up then down: every frequency is visited once in the first
        # half and once, mirrored, in the second, so both parts of the interleaved
        # estimation/held-out split see it (a single sweep would give them disjoint bands)
        duration = rng.uniform(3.0, 4.0)
        n = int(duration * fs)
        half = n // 2
        f0, f1 = 2.0, 3000.0
        tau = np.arange(n) / fs
        tt = np.where(np.arange(n) < half, tau, (n - np.arange(n)) / fs)
        k = math.log(f1 / f0) / (half / fs)
        freq = f0 * np.exp(k * tt)
        phase = 2 * np.pi * np.cumsum(freq) / fs
        amp = rng.uniform(8.0, 15.0)
        w = _ramp_in(int(0.2 * fs), n)
        offset = max(rng.uniform(20.0, 30.0), amp + 3.0) if contact else 0.0
        return w * (offset + amp * np.sin(phase))
    raise ValueError(f'unknown excitation {kind!r}')


# ---------------------------------------------------------------- effects
def _noise_free(params: dict) -> dict:
    p = dict(params)
    p.update(NOISE_FREE)
    return p


def simulate(params: dict, u: np.ndarray, seed: int | None = None) -> dict[str, np.ndarray]:
    """Outputs of ``params`` for voltage ``u`` (noise as in params, seeded)."""
    res = CantileverPlant(params, seed=seed).simulate(u)
    return {'force': res.force, 'deflection': res.deflection,
            'deflection_true': res.deflection_true, 'in_contact': res.in_contact}


def _primary(mode: str) -> str:
    return 'force' if mode == 'contact' else 'deflection'


class _Concealer:
    """Builds the truth's parameter changes for one effect at strength s in (0, 1]."""

    def __init__(self, effect: str, case: CaseSpec, model: dict, u: np.ndarray,
                 rng: np.random.Generator, base_out: dict):
        self.effect = effect
        self.case = case
        self.model = model
        self.u = u
        self.rng = rng
        self.base_out = base_out
        self.variant = ''
        self.duration = u.size / SAMPLE_RATE
        self.amp = float(np.max(np.abs(u)))
        self._draw()

    def _draw(self) -> None:
        r, e = self.rng, self.effect
        if e == 'hysteresis':
            self.beta = r.uniform(0.5, 2.0) / self.amp
            self.ratio = r.uniform(-0.5, 0.5)
            self.variant = f'beta*A {self.beta * self.amp:.2g}'
        elif e == 'creep':
            n_terms = int(r.integers(1, 3))
            self.taus = sorted(r.uniform(0.05, 0.4, n_terms) * self.duration)
            self.weights = r.uniform(0.4, 1.0, n_terms)
            self.variant = f'{n_terms} term(s)'
        elif e == 'object_dynamics':
            d = np.array([r.uniform(-1.0, -0.3), r.uniform(-1, 1), r.uniform(-1, 1)])
            self.direction = d / np.linalg.norm(d)
            self.variant = 'stiffness/damping/mass'
        elif e == 'second_mode':
            # inside the band the recording excites (multisine and chirp reach 3 kHz; a
            # mode above it changes the response only through its static share, which no
            # recording then tells from a lighter first mode)
            f_top = 4000.0 if self.case.excitation == 'steps' else 2800.0
            self.f2 = math.exp(r.uniform(math.log(1500.0), math.log(f_top)))
            self.zeta2 = r.uniform(0.01, 0.05)
            self.variant = f'{self.f2:.0f} Hz'
        elif e == 'delay':
            self.variant = 'transport delay'
        elif e == 'amplifier':
            kind = self.case.excitation
            options = []
            if kind == 'steps':
                options.append('slew')
            if self.case.mode == 'free':
                options.append('saturation')
            if kind == 'sine':
                options = ['saturation']
            if self.case.mode == 'contact' and kind != 'sine':
                options.append('bandwidth')
            self.variant = str(r.choice(options))
        elif e == 'thermal_drift':
            # warm-up time constants of seconds and more (the candidate's lower bound is 1 s)
            self.tau = max(1.5, r.uniform(0.3, 3.0) * self.duration)
            self.sign = float(r.choice([-1.0, 1.0]))
            self.variant = f'tau {self.tau:.2g} s'
        elif e == 'sensor_dynamics':
            if self.case.mode == 'contact' and self.case.excitation != 'sine' and \
                    r.random() < 0.6:
                self.variant = 'force filter'
            else:
                self.variant = 'offset drift'
            self.sign = float(r.choice([-1.0, 1.0]))
        elif e == 'contact_nonlinearity':
            self.exponent_sign = 1.0        # stiffening contact (Hertz: 1.5)
            comp = self.base_out['deflection_true'][self.base_out['in_contact']]
            comp = comp[comp > 0]
            q = r.uniform(0.2, 0.8)
            self.cref = float(np.quantile(comp, q)) if comp.size else 2e-6
            self.variant = f'c_ref at the {100 * q:.0f} % compression quantile'
        else:
            raise ValueError(e)

    def changes(self, s: float) -> dict:
        e, m = self.effect, self.model
        if e == 'hysteresis':
            return {'hysteresis.enabled': True, 'hysteresis.alpha': 0.6 * s,
                    'hysteresis.beta': self.beta, 'hysteresis.gamma': self.ratio * self.beta}
        if e == 'creep':
            dp = m['dynamics.dp']
            return {'creep.enabled': True,
                    'creep.gains': [float(0.3 * s * dp * w) for w in self.weights],
                    'creep.time_constants': [float(t) for t in self.taus]}
        if e == 'object_dynamics':
            from ..physics import OBJECT_PRESETS
            ke, ce, me = OBJECT_PRESETS[m['object.preset']]
            f = np.exp(s * math.log(40.0) * self.direction)
            return {'object.preset': 'custom', 'object.stiffness': float(ke * f[0]),
                    'object.damping': float(ce * f[1]), 'object.mass': float(me * f[2])}
        if e == 'second_mode':
            # a bending mode's share of the tip deflection stays small (<= 15 %)
            return {'second_mode.enabled': True, 'second_mode.frequency': self.f2,
                    'second_mode.damping': self.zeta2, 'second_mode.weight': 0.15 * s}
        if e == 'delay':
            n = max(1, int(round(s * 60)))
            return {'delay.enabled': True, 'delay.time': n / SAMPLE_RATE}
        if e == 'amplifier':
            if self.variant == 'slew':
                rate = float(np.max(np.abs(np.diff(self.u)))) * SAMPLE_RATE
                return {'amplifier.enabled': True, 'amplifier.bandwidth': NO_FILTER_HZ,
                        'amplifier.slew_rate': rate / (1.0 + 400.0 * s)}
            if self.variant == 'bandwidth':
                return {'amplifier.enabled': True, 'amplifier.slew_rate': 1e12,
                        'amplifier.bandwidth': 5000.0 * (30.0 / 5000.0) ** s}
            hi, lo = float(np.max(self.u)), float(np.min(self.u))
            out = {'amplifier.voltage_max': hi * (1.0 - 0.6 * s)}
            if lo < 0:
                out['amplifier.voltage_min'] = lo * (1.0 - 0.6 * s)
            return out
        if e == 'thermal_drift':
            return {'thermal_drift.enabled': True, 'thermal_drift.amplitude': self.sign * 0.4 * s,
                    'thermal_drift.time_constant': self.tau}
        if e == 'sensor_dynamics':
            if self.variant == 'force filter':
                return {'sensor_dynamics.enabled': True,
                        'force_sensor.bandwidth': 5000.0 * (30.0 / 5000.0) ** s,
                        'deflection_sensor.bandwidth': NO_FILTER_HZ,
                        'force_sensor.offset_drift': 0.0,
                        'deflection_sensor.offset_drift': 0.0}
            k = _primary(self.case.mode)
            spread = float(np.std(self.base_out[k]))
            rate = self.sign * 0.3 * s * spread / self.duration
            return {'sensor_dynamics.enabled': True,
                    'force_sensor.bandwidth': NO_FILTER_HZ,
                    'deflection_sensor.bandwidth': NO_FILTER_HZ,
                    'force_sensor.offset_drift': rate if k == 'force' else 0.0,
                    'deflection_sensor.offset_drift': rate if k == 'deflection' else 0.0}
        if e == 'contact_nonlinearity':
            return {'contact_nonlinearity.enabled': True,
                    'contact_nonlinearity.exponent': 1.0 + self.exponent_sign * 0.8 * s,
                    'contact_nonlinearity.reference_compression': self.cref}
        raise ValueError(e)


def _model_for(effects: tuple[str, ...], preset: str) -> dict:
    """The model to diagnose: the paper's plant, minus the block of a concealed
    hysteresis or creep."""
    model = CantileverPlant({'object.preset': preset}).params
    if 'hysteresis' in effects:
        model['hysteresis.enabled'] = False
    if 'creep' in effects:
        model['creep.enabled'] = False
    return model


def _refit_dp(model: dict, u: np.ndarray, target: np.ndarray, k: str) -> float:
    """The least-squares piezo gain of ``model`` for the noise-free ``target`` output:
    the output is affine in dp (creep and hysteresis state do not depend on it)."""
    dp = model['dynamics.dp']
    y1 = simulate(_noise_free(model), u)[k]
    y2 = simulate(_noise_free(dict(model, **{'dynamics.dp': 1.1 * dp})), u)[k]
    slope = (y2 - y1) / (0.1 * dp)
    c = y1 - slope * dp
    den = float(np.dot(slope, slope))
    return float(np.dot(slope, target - c) / den) if den > 0 else dp


def generate_case(spec: CaseSpec) -> Case:
    """Build one case (deterministic in ``spec``).

    If the effects cannot be concealed at 2-5 % in the spec's excitation (eight draws),
    the other compatible excitations (then the other contact mode) are tried in turn;
    the case's spec then names the excitation and mode used.
    """
    kinds = [spec.excitation] + [k for k in ('steps', 'sine', 'multisine', 'chirp')
                                 if k != spec.excitation
                                 and all(k in COMPATIBLE[e] for e in spec.effects)]
    modes = [spec.mode] + [m for m in ('contact', 'free') if m != spec.mode
                           and not any(e in CONTACT_ONLY for e in spec.effects)]
    error = None
    for mode in modes:
        for kind in kinds:
            try:
                return _generate(CaseSpec(spec.index, spec.effects, kind, mode, spec.seed))
            except RuntimeError as exc:
                error = exc
    raise error


def _generate(spec: CaseSpec) -> Case:
    rng = np.random.default_rng([int(spec.seed), int(spec.index), 0x5EED])
    preset = 'none'
    if spec.mode == 'contact':
        preset = 'flexible' if ('contact_nonlinearity' in spec.effects
                                or rng.random() < 0.6) else 'rigid'
    for attempt in range(8):
        u = excitation(spec.excitation, spec.mode, rng)
        model = _model_for(spec.effects, preset)
        k = _primary(spec.mode)
        base_out = simulate(_noise_free(model), u)
        truth_changes: dict[str, Any] = {}
        sizes, variants = {}, {}
        ok = True
        for effect in spec.effects:
            conceal = _Concealer(effect, spec, model, u, rng, base_out)
            target = rng.uniform(*SIZE_RANGE)
            strength, size = _strength_for(conceal, model, truth_changes, u, k, target)
            if strength is None:
                ok = False
                break
            alone = dict(model)
            alone.update(conceal.changes(strength))
            if not _balanced(simulate(_noise_free(alone), u)[k] - base_out[k]):
                ok = False
                break
            truth_changes.update(conceal.changes(strength))
            sizes[effect] = size
            variants[effect] = conceal.variant
        if not ok:
            continue
        truth = dict(model)
        truth.update(truth_changes)
        if 'hysteresis' in spec.effects or 'creep' in spec.effects:
            target_out = simulate(_noise_free(truth), u)[k]
            model['dynamics.dp'] = _refit_dp(model, u, target_out, k)
            truth_nf = simulate(_noise_free(truth), u)
            model_nf = simulate(_noise_free(model), u)
            for effect in spec.effects:
                if effect in ('hysteresis', 'creep'):
                    sizes[effect] = float(np.std(truth_nf[k] - model_nf[k]) /
                                          np.std(model_nf[k]))
        truth_nf = simulate(_noise_free(truth), u)
        if spec.effects and not _balanced(truth_nf[k] - simulate(_noise_free(model), u)[k]):
            continue
        # sensor noise: a drawn share of each output's RMS
        noise_rel = float(rng.uniform(0.002, 0.01))
        for name, sensor in (('force', 'force_sensor'), ('deflection', 'deflection_sensor')):
            spread = float(np.std(truth_nf[name]))
            if spread <= 0:
                spread = 1e-3 if name == 'force' else 1e-6
            level = noise_rel * spread
            for p in (truth, model):
                p[f'{sensor}.noise_std'] = level
                p[f'{sensor}.resolution'] = min(p[f'{sensor}.resolution'], 0.2 * level)
        seed = int(rng.integers(0, 2 ** 31))
        out = simulate(truth, u, seed=seed)
        rec = Recording.from_arrays(u, SAMPLE_RATE, force=out['force'],
                                    deflection=out['deflection'],
                                    source=f'suite case {spec.index} ({spec.label})')
        return Case(spec=spec, recording=rec, model=model, truth=truth, sizes=sizes,
                    variants=variants, noise_relative=noise_rel)
    raise RuntimeError(f'case {spec.index}: could not conceal {spec.label} in '
                       f'{spec.excitation}/{spec.mode} at 2-5 % of the RMS')


def _balanced(effect: np.ndarray, blocks: int = 16) -> bool:
    """True if the effect shows in both the estimation and the held-out part (each
    holds 20-80 % of its energy) and is not one event (no 10 ms window holds half of it): an effect that is a single impact cannot be learnt on one part
    and shown on the other, by any tool."""
    from .metrics import split_masks
    est, _ = split_masks(effect.size, blocks)
    e2 = effect ** 2
    total = float(e2.sum())
    if total <= 0:
        return False
    share = float(e2[est].sum()) / total
    w = max(1, int(0.01 * SAMPLE_RATE))
    windows = np.add.reduceat(e2, np.arange(0, e2.size, w))
    return 0.2 <= share <= 0.8 and float(windows.max()) < 0.5 * total


def _strength_for(conceal: _Concealer, model: dict, others: dict, u: np.ndarray, k: str,
                  target: float) -> tuple[float | None, float]:
    """Bisection on the strength s so that the effect alone changes output ``k`` by
    ``target`` of its RMS (for a concealed hysteresis/creep, after the dp refit)."""
    refit = conceal.effect in ('hysteresis', 'creep')
    base = dict(model)
    base.update(others)
    y0 = simulate(_noise_free(base), u)[k]
    spread = float(np.std(y0))
    if spread <= 0:
        return None, 0.0

    def size(s):
        truth = dict(base)
        truth.update(conceal.changes(s))
        with np.errstate(all='ignore'):
            y1 = simulate(_noise_free(truth), u)[k]
        if not np.all(np.isfinite(y1)):
            return math.inf           # unstable at this strength: too strong
        if refit:
            dp = _refit_dp(base, u, y1, k)
            y0r = simulate(_noise_free(dict(base, **{'dynamics.dp': dp})), u)[k]
            return float(np.std(y1 - y0r) / np.std(y0r))
        with np.errstate(all='ignore'):
            value = float(np.sqrt(np.mean((y1 - y0) ** 2)) / spread)
        return value if math.isfinite(value) else math.inf

    lo, hi = 0.0, 1.0
    s_hi = size(hi)
    if s_hi < target:
        return (1.0, s_hi) if s_hi >= SIZE_RANGE[0] else (None, s_hi)
    best = (hi, s_hi)
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        s_mid = size(mid)
        if abs(s_mid - target) < abs(best[1] - target):
            best = (mid, s_mid)
        if s_mid > target:
            hi = mid
        else:
            lo = mid
        if abs(s_mid - target) < 0.02 * target:
            break
    if not (SIZE_RANGE[0] * 0.9 <= best[1] <= SIZE_RANGE[1] * 1.1):
        return None, best[1]
    return best


# ---------------------------------------------------------------- the suite
def _modes_for(effect: str) -> tuple[str, ...]:
    return ('contact',) if effect in CONTACT_ONLY else ('free', 'contact')


PAIRS = (('delay', 'thermal_drift'), ('second_mode', 'thermal_drift'),
         ('sensor_dynamics', 'second_mode'), ('creep', 'delay'),
         ('object_dynamics', 'delay'), ('amplifier', 'thermal_drift'),
         ('contact_nonlinearity', 'delay'), ('hysteresis', 'second_mode'))


def suite_specs(seed: int = 0, per_effect: int = 8, pairs: int = 16, clean: int = 24
                ) -> list[CaseSpec]:
    """The full suite: ``per_effect`` cases of each effect (excitations and modes in
    turn), ``pairs`` two-effect cases and ``clean`` clean ones."""
    rng = np.random.default_rng([seed, 1])
    specs: list[CaseSpec] = []
    idx = 0
    for effect in EFFECTS:
        kinds = COMPATIBLE[effect]
        modes = _modes_for(effect)
        combos = [(k, m) for k in kinds for m in modes]
        order = rng.permutation(len(combos))
        for j in range(per_effect):
            kind, mode = combos[order[j % len(combos)]]
            specs.append(CaseSpec(idx, (effect,), kind, mode, seed))
            idx += 1
    for j in range(pairs):
        a, b = PAIRS[j % len(PAIRS)]
        kinds = [k for k in COMPATIBLE[a] if k in COMPATIBLE[b]]
        modes = [m for m in _modes_for(a) if m in _modes_for(b)]
        kind = kinds[int(rng.integers(len(kinds)))]
        mode = modes[int(rng.integers(len(modes)))]
        specs.append(CaseSpec(idx, (a, b), kind, mode, seed))
        idx += 1
    kinds = ('steps', 'sine', 'multisine', 'chirp')
    for j in range(clean):
        specs.append(CaseSpec(idx, (), kinds[j % 4], ('free', 'contact')[(j // 4) % 2], seed))
        idx += 1
    return specs


def reduced_specs(seed: int = 0) -> list[CaseSpec]:
    """One case per effect, one pair and three clean cases (the default test run)."""
    picks = {'hysteresis': ('sine', 'free'), 'creep': ('steps', 'contact'),
             'object_dynamics': ('steps', 'contact'), 'second_mode': ('chirp', 'free'),
             'delay': ('steps', 'contact'), 'amplifier': ('steps', 'free'),
             'thermal_drift': ('sine', 'contact'), 'sensor_dynamics': ('chirp', 'contact'),
             'contact_nonlinearity': ('sine', 'contact')}
    specs = [CaseSpec(1000 + i, (e,), *picks[e], seed) for i, e in enumerate(EFFECTS)]
    specs.append(CaseSpec(1100, ('delay', 'thermal_drift'), 'steps', 'free', seed))
    specs += [CaseSpec(1200, (), 'steps', 'contact', seed),
              CaseSpec(1201, (), 'multisine', 'free', seed),
              CaseSpec(1202, (), 'sine', 'contact', seed)]
    return specs


def write_case(case: Case, directory: str) -> dict:
    """Write ``case`` as ``DIR/case_NNN/{recording (bag), model.yaml, truth.json}``."""
    from ..params import dump_params_file
    from ..sim.recording import write_simulation_bag
    from ..physics import SimResult

    base = os.path.join(directory, f'case_{case.spec.index:04d}')
    os.makedirs(base, exist_ok=True)
    rec = case.recording
    n = len(rec)
    sim = SimResult(t=rec.t, force=rec.outputs['force'], deflection=rec.outputs['deflection'],
                    force_true=rec.outputs['force'], deflection_true=rec.outputs['deflection'],
                    in_contact=np.zeros(n, bool), voltage=rec.voltage, psi=np.zeros(n))
    bag = os.path.join(base, 'recording')
    if not os.path.exists(bag):
        write_simulation_bag(bag, sim, rec.voltage)
    dump_params_file(os.path.join(base, 'model.yaml'), {'cantilever': case.model},
                     header=f'model for {case.describe()}')
    info = {'spec': asdict(case.spec), 'sizes': case.sizes, 'variants': case.variants,
            'noise_relative': case.noise_relative, 'truth': case.truth,
            'description': case.describe()}
    with open(os.path.join(base, 'truth.json'), 'w', encoding='utf-8') as stream:
        json.dump(info, stream, indent=2, default=float)
    return info


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m piezo_force_control.diagnose.suite',
        description='Write the seeded proof suite of the mismatch diagnosis (bags, model '
                    'params files, truth).')
    parser.add_argument('--out', required=True, help='directory to write the cases into')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--reduced', action='store_true',
                        help='only the reduced suite of the default tests')
    parser.add_argument('--per-effect', type=int, default=8)
    parser.add_argument('--pairs', type=int, default=16)
    parser.add_argument('--clean', type=int, default=24)
    args = parser.parse_args(argv)
    specs = (reduced_specs(args.seed) if args.reduced else
             suite_specs(args.seed, args.per_effect, args.pairs, args.clean))
    os.makedirs(args.out, exist_ok=True)
    for spec in specs:
        case = generate_case(spec)
        write_case(case, args.out)
        print(case.describe(), file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
