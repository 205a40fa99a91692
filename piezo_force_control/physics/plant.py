"""The simulated force cantilever: the physics blocks composed into one plant.

:class:`CantileverPlant` validates the blocks' parameters (one flat, dotted params dict,
as in ``config/cantilever.yaml``), turns them into the exact zero-order-hold coefficients
of the one kernel (:mod:`~piezo_force_control.physics.kernel`) and keeps the state. The
same object serves the ``cantilever`` node (``step`` one sample at a time), ``simulate``
(``simulate`` a whole signal) and the closed loop, so all three give the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.linalg

from ..errors import InputError
from ..contract import FINGER_DRIVERS, VOLTAGE_DRIVERS
from ..params import ParamSpec, load_params_file, non_negative, positive, seed_range
from . import kernel as K
from .acquisition import AcquisitionLatency
from .amplifier import VoltageAmplifier
from .block import PhysicsBlock
from .contact_nonlinearity import ContactNonlinearity
from .creep import LinearCreep
from .delay import TransportDelay
from .dynamics import CantileverDynamics
from .hysteresis import Hysteresis
from .micro_object import MicroObject
from .noise import NoiseStream
from .paired_finger import PairedFinger
from .second_mode import SecondMode
from .sensor import DeflectionSensor, ForceSensor
from .sensor_dynamics import SensorDynamics
from .thermal_drift import ThermalDrift

#: every block of the plant, in signal order
BLOCKS: tuple[type[PhysicsBlock], ...] = (
    TransportDelay, VoltageAmplifier, Hysteresis, LinearCreep, ThermalDrift,
    CantileverDynamics, SecondMode, MicroObject, PairedFinger, ContactNonlinearity,
    ForceSensor, DeflectionSensor, SensorDynamics, AcquisitionLatency,
)

GENERAL_SPECS = (
    ParamSpec('sample_rate', 10000.0, 'Hz', 'plant and sensor sample rate (ZOH voltage)',
              (positive,)),
    ParamSpec('seed', 0, '', 'seed of the sensor noise (same seed, same samples)',
              (seed_range,)),
)

def _node_names(value: Any) -> str | None:
    """ROS node names (relative or absolute): letters, digits, '_' and '/'."""
    import re
    for name in value:
        if name == '*':
            continue
        if not isinstance(name, str) or not re.fullmatch(r'/?([A-Za-z_][A-Za-z0-9_]*/)*'
                                                         r'[A-Za-z_][A-Za-z0-9_]*', name):
            return f'must be node names, got {name!r}'
    return None


#: parameters of the cantilever node itself, allowed in the same params-file section
NODE_SPECS = (
    ParamSpec('clock_mode', 'lockstep', '', 'lockstep (sim time, owns /clock) | wall'),
    ParamSpec('lockstep_timeout', 1.0, 's',
              'wall time to wait for the voltage of a step before stepping anyway',
              (positive,)),
    ParamSpec('start_timeout', 10.0, 's',
              'wall time to wait for a matched voltage publisher before starting',
              (non_negative,)),
    ParamSpec('start_subscribers', 1, '',
              'lockstep: subscribers the force publisher must see before the first sample '
              '(a listener the publisher has not yet discovered misses the first samples)',
              (non_negative,)),
    ParamSpec('start_deflection_subscribers', 0, '',
              'lockstep: subscribers the deflection publisher must see before the first '
              'sample', (non_negative,)),
    ParamSpec('start_finger_subscribers', 0, '',
              'lockstep: subscribers the finger-tip publisher (paired_finger) must see '
              'before the first sample', (non_negative,)),
    ParamSpec('start_clock_subscribers', 0, '',
              'lockstep: subscribers the /clock publisher must see before the first sample '
              '(a recorder logging at sim time)', (non_negative,)),
    ParamSpec('start_diagnostics_subscribers', 0, '',
              'lockstep: readers the /diagnostics publisher must see before the first '
              'sample (bringup\'s probe and a recorder: the final status reaches them)',
              (non_negative,)),
    ParamSpec('duration', 0.0, 's', 'simulated time after which the node stops (0: never)',
              (non_negative,)),
    ParamSpec('frame_id', 'force_cantilever_tip', '', 'frame_id of the force messages'),
    ParamSpec('lockstep_inputs', ['voltage'], '',
              'topics awaited each step: voltage, and finger when the finger is simulated'),
    ParamSpec('voltage_drivers', list(VOLTAGE_DRIVERS), '',
              'nodes that may drive the piezo (names in the cantilever\'s namespace, or '
              'absolute): voltages from any other publisher are ignored and the publisher '
              'named (node, GID) on /diagnostics; lockstep starts only on a driver\'s '
              'publisher; ["*"]: any publisher, through a plain subscription (measured: '
              '40-80 us less per voltage, composed graph 25-40 % faster)', (_node_names,)),
    ParamSpec('finger_drivers', list(FINGER_DRIVERS), '',
              'paired_finger: nodes whose finger/actuation may drive the finger\'s tip '
              '(as voltage_drivers: any other publisher is ignored and named; ["*"]: any)',
              (_node_names,)),
    ParamSpec('max_force', 0.05, 'N',
              'the plant\'s own guard: beyond this measured force the amplifier applies '
              '0 V instead of the commanded voltage', (positive,)),
)


@dataclass(frozen=True)
class PlantSample:
    """One measurement at time ``t`` (s): sensors and the true values behind them."""

    t: float
    force: float            #: measured manipulation force, N
    deflection: float       #: measured tip deflection, m
    force_true: float       #: true manipulation force Fm, N
    deflection_true: float  #: true deflection, m
    in_contact: bool
    voltage: float          #: voltage applied over the period before t, V
    psi: float              #: static deflection psi(U) over that period, m


@dataclass
class SimResult:
    """Arrays of a simulation, one entry per sample time ``t`` (s)."""

    t: np.ndarray
    force: np.ndarray
    deflection: np.ndarray
    force_true: np.ndarray
    deflection_true: np.ndarray
    in_contact: np.ndarray
    voltage: np.ndarray
    psi: np.ndarray
    params: dict[str, Any] = field(default_factory=dict)
    #: m, the finger's tip position (paired: simulated; else the position input held)
    finger: np.ndarray | None = None

    @classmethod
    def from_columns(cls, t: np.ndarray, out: np.ndarray, params: dict) -> 'SimResult':
        """From the kernel's output (one row per quantity; views, no copies)."""
        return cls(t=t, force=out[K.O_FORCE], deflection=out[K.O_DEFL],
                   force_true=out[K.O_FORCE_TRUE], deflection_true=out[K.O_DEFL_TRUE],
                   in_contact=out[K.O_CONTACT] > 0.5, voltage=out[K.O_VOLTAGE],
                   psi=out[K.O_PSI], params=params, finger=out[K.O_FINGER])


def _no_noise() -> float:
    """The draw of a noiseless sensor."""
    return 0.0


def _object_relaxation(ke: float, ce: float, me: float, present: bool,
                       period: float) -> np.ndarray:
    """Transition matrix of the object's (compression, rate) relaxing on its own over
    ``period`` s while out of contact."""
    if not present:
        return np.zeros((2, 2))
    if me > 0:
        phi, _ = _zoh(np.array([[0.0, 1.0], [-ke / me, -ce / me]]), np.zeros((2, 1)), period)
        return phi
    if ce > 0:
        return np.array([[math.exp(-ke * period / ce), 0.0], [0.0, 0.0]])
    return np.zeros((2, 2))


def _zoh(a: np.ndarray, b: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of x' = A x + B u."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    e = scipy.linalg.expm(block * period)
    return e[:n, :n].copy(), e[:n, n:].copy()


class PlantConfig:
    """Validated blocks of one plant and the kernel coefficients they give."""

    def __init__(self, params: Mapping[str, Any] | None = None, where: str = ''):
        params = dict(params or {})
        known = {s.name for s in CantileverPlant.parameter_specs()}
        node_only = {s.name for s in NODE_SPECS}
        prefix = f'{where}: ' if where else ''
        for name in params:
            if name not in known and name not in node_only:
                raise InputError(f'{prefix}{name}: unknown parameter')
        general = {s.name: params[s.name] for s in GENERAL_SPECS if s.name in params}
        self.general = {s.name: (s.coerce(general[s.name], where) if s.name in general
                                 else s.default) for s in GENERAL_SPECS}
        self.blocks: dict[str, PhysicsBlock] = {}
        for block_type in BLOCKS:
            head = block_type.name + '.'
            mine = {n[len(head):]: v for n, v in params.items() if n.startswith(head)}
            self.blocks[block_type.name] = block_type(mine, where)
        self.params = self.to_params()
        self._where = prefix
        self._build()

    def __getitem__(self, name: str) -> PhysicsBlock:
        return self.blocks[name]

    @property
    def sample_period(self) -> float:
        return 1.0 / self.general['sample_rate']

    def to_params(self) -> dict[str, Any]:
        out = dict(self.general)
        for block in self.blocks.values():
            out.update(block.to_params())
        return out

    def object_properties(self) -> tuple[float, float, float] | None:
        """``(ke, ce, me)`` of the object in contact, or None without an object."""
        obj = self.blocks['object']
        return obj.properties() if obj.present else None

    def _build(self) -> None:
        T = self.sample_period
        b = self.blocks
        dyn = b['dynamics']
        p = np.zeros(K.P_SIZE)
        p[K.P_T] = T
        p[K.P_DP] = dyn['dp']
        p[K.P_SP] = dyn['sp']
        hyst = b['hysteresis']
        p[K.P_HYST_ON] = float(hyst.enabled)
        p[K.P_BW_ALPHA], p[K.P_BW_BETA], p[K.P_BW_GAMMA] = (
            hyst['alpha'], hyst['beta'], hyst['gamma'])
        p[K.P_HYST_PI] = float(hyst.law == 'prandtl_ishlinskii')
        thresholds, weights = hyst['play_thresholds'], hyst['play_weights']
        p[K.P_PLAY_N] = len(thresholds)
        p[K.P_PLAY_R:K.P_PLAY_R + len(thresholds)] = thresholds
        p[K.P_PLAY_W:K.P_PLAY_W + len(weights)] = weights
        creep = b['creep']
        if creep.enabled:
            p[K.P_CREEP_N] = len(creep['gains'])
            for i, (k_i, tau_i) in enumerate(zip(creep['gains'], creep['time_constants'])):
                decay = math.exp(-T / tau_i)
                p[K.P_CREEP_DECAY + i] = decay
                p[K.P_CREEP_GAIN + i] = k_i * (1.0 - decay)
        thermal = b['thermal_drift']
        p[K.P_THERM_ON] = float(thermal.enabled)
        p[K.P_THERM_AMP] = thermal['amplitude']
        p[K.P_THERM_TAU] = thermal['time_constant']
        p[K.P_THERM_DRIVE] = float(thermal['drive'] == 'voltage')
        p[K.P_THERM_DECAY] = math.exp(-T / thermal['time_constant'])
        p[K.P_THERM_VREF] = thermal['reference_voltage']
        amp = b['amplifier']
        p[K.P_AMP_ON] = float(amp.enabled)
        p[K.P_VMIN], p[K.P_VMAX] = amp['voltage_min'], amp['voltage_max']
        p[K.P_AMP_ALPHA] = math.exp(-2.0 * math.pi * amp['bandwidth'] * T)
        p[K.P_SLEW_STEP] = amp['slew_rate'] * T
        obj = b['object']
        p[K.P_OBJ_PRESENT] = float(obj.present)
        p[K.P_GAP] = obj['gap']
        p[K.P_SUBSTEPS] = obj['touch_substeps'] if obj.present else 1
        ke, ce, me = obj.properties() if obj.present else (0.0, 0.0, 0.0)
        p[K.P_KE] = ke
        cn = b['contact_nonlinearity']
        p[K.P_CN_ON] = float(cn.enabled and obj.present)
        p[K.P_CN_EXP] = cn['exponent']
        p[K.P_CN_CREF] = cn['reference_compression']
        sd_on = b['sensor_dynamics'].enabled
        fs, ds = b['force_sensor'], b['deflection_sensor']
        p[K.P_SD_ON] = float(sd_on)
        p[K.P_F_ALPHA] = math.exp(-2.0 * math.pi * fs['bandwidth'] * T)
        p[K.P_D_ALPHA] = math.exp(-2.0 * math.pi * ds['bandwidth'] * T)
        p[K.P_F_DRIFT] = fs['offset_drift'] * T
        p[K.P_D_DRIFT] = ds['offset_drift'] * T
        p[K.P_F_NOISE], p[K.P_F_RES] = fs['noise_std'], fs['resolution']
        p[K.P_D_NOISE], p[K.P_D_RES] = ds['noise_std'], ds['resolution']
        delay = b['delay']
        p[K.P_DELAY_N] = round(delay['time'] / T) if delay.enabled else 0
        latency = b['acquisition']['latency']
        if latency >= T:
            raise InputError(f'{self._where}acquisition.latency: must be below one sample '
                             f'period ({T:.6g} s; whole periods are the delay block\'s), '
                             f'got {latency}')
        p[K.P_LAT_ON] = float(latency > 0.0)
        finger = b['paired_finger']
        p[K.P_PAIRED] = float(finger.enabled)
        self.p = p
        self._build_mechanics(T, dyn, b['second_mode'], ke, ce, me, obj.present,
                              int(p[K.P_SUBSTEPS]), latency,
                              finger if finger.enabled else None)

    def _build_mechanics(self, T, dyn, mode2, ke, ce, me, present, substeps,
                         latency=0.0, finger=None) -> None:
        """Exact ZOH matrices of the cantilever modes, free and in contact (Eq. 4-6).

        State [x1, v1, x2, v2] (modal deflections), inputs [psi, F_ext, q - gap, F_nl].
        Each mode: a_i x_i'' + b_i x_i' + x_i = psi + sp (F_ext - Fm); delta = sum w_i x_i.
        In contact Fm = me c'' + ce c' + ke c + F_nl with c = delta + q - gap, solved for
        Fm algebraically (the object's mass loads the modes). With the paired ``finger``
        the state has its tip too, [.., y, y'] with y = q - gap, and the third input is
        psi_f - gap: a_f y'' + b_f y' + y = psi_f - gap - sp_f Fm, c = delta + y (the
        object's mass loads both tips).
        """
        sp = dyn['sp']
        a2, b2 = mode2.modal_coefficients()
        w2 = mode2['weight'] if mode2.enabled else 0.0
        modes = [(dyn['a'], dyn['b'], 1.0 - w2, sp), (a2, b2, w2, sp)]   # a, b, w, s
        if finger is not None:
            modes.append((finger['a'], finger['b'], 1.0, finger['sp']))
        ns = 2 * len(modes)
        S = sum(w / a for a, b, w, s in modes[:2])
        # (the expressions of the unpaired plant keep their order: the same numbers)
        D = 1.0 + me * sp * S + (me * finger['sp'] / finger['a'] if finger else 0.0)
        A0 = np.zeros((ns, ns))
        Bp = np.zeros(ns)            # d/dt of the state per metre of a mode's input
        compliance = np.zeros(ns)    # each row's elastic constant (Fm pushes back by it)
        kz = np.zeros(ns)
        for i, (a, b, w, s) in enumerate(modes):
            A0[2 * i, 2 * i + 1] = 1.0
            A0[2 * i + 1, 2 * i] = -1.0 / a
            A0[2 * i + 1, 2 * i + 1] = -b / a
            Bp[2 * i + 1] = 1.0 / a
            compliance[2 * i:2 * i + 2] = s
            kz[2 * i] = (-me * w / a + ke * w) / D
            kz[2 * i + 1] = (-me * w * b / a + ce * w) / D
        B_free = np.zeros((ns, 4))
        B_free[:4, 0] = Bp[:4]                 # the force cantilever: psi, F_ext
        B_free[:4, 1] = sp * Bp[:4]
        B_free[4:, 2] = Bp[4:]                 # the finger: psi_f - gap
        if finger is None:
            ku = np.array([me * S, me * S * sp, ke, 1.0]) / D
        else:
            ku = np.array([me * S, me * S * sp, me / finger['a'], 1.0]) / D
        A_c = A0 - np.outer(Bp, kz) * compliance[:, None]
        B_c = B_free - np.outer(Bp, ku) * compliance[:, None]
        self.phi_f, self.gam_f = _zoh(A0, B_free, T)
        self.phi_c, self.gam_c = _zoh(A_c, B_c, T)
        self.kz, self.ku = kz, ku
        self.wv = np.array([1.0 - w2, w2])
        self.phi_o = _object_relaxation(ke, ce, me, present, T)
        # the same over a sub-step: the sample of the first touch (micro_object.py); one
        # sub-step is the sample itself (the kernel does not sub-step then)
        if substeps > 1:
            h = T / substeps
            touch = [*_zoh(A0, B_free, h), *_zoh(A_c, B_c, h)]
            self.phi_os = _object_relaxation(ke, ce, me, present, h)
        else:
            touch = [self.phi_f, self.gam_f, self.phi_c, self.gam_c]
            self.phi_os = self.phi_o
        # over the period less the acquisition latency: the state the sensors sample
        if latency > 0.0:
            late = [*_zoh(A0, B_free, T - latency), *_zoh(A_c, B_c, T - latency)]
        else:
            late = [self.phi_f, self.gam_f, self.phi_c, self.gam_c]
        # one stack: the input matrices (ns x 4) padded to ns columns (the kernel reads 4)
        width = max(ns, 4)
        self.sub = np.ascontiguousarray(np.stack(
            [np.pad(m, ((0, width - ns), (0, width - m.shape[1]))) for m in touch + late]))

    def kernel_coefficients(self) -> tuple[np.ndarray, ...]:
        return (self.p, self.phi_f, self.gam_f, self.phi_c, self.gam_c, self.kz, self.ku,
                self.wv, self.phi_o, self.sub, self.phi_os)


class CantileverPlant:
    """The simulated force cantilever (with its micro-object and sensors).

    Parameters
    ----------
    params : mapping, optional
        Flat dotted parameters (``object.preset``, ``dynamics.a`` ...); missing ones take
        their defaults, unknown or invalid ones raise :class:`InputError`.
    seed : int, optional
        Noise seed; overrides the ``seed`` parameter.
    where : str
        Prefix for error messages (the params file).

    Notes
    -----
    Time advances in periods of ``1/sample_rate``; the measurement at t_k is taken just
    before the voltage u_k is applied, which is then held over [t_k, t_k + T).
    """

    def __init__(self, params: Mapping[str, Any] | None = None, seed: int | None = None,
                 where: str = ''):
        self.config = PlantConfig(params, where)
        self._row = np.zeros((K.O_SIZE, 1))
        self._work = np.zeros(K.W_SIZE)
        self.reset(seed)

    # --- construction -----------------------------------------------------------------
    @classmethod
    def parameter_specs(cls) -> list[ParamSpec]:
        """Every plant parameter (general + each block's), with defaults and units."""
        specs = list(GENERAL_SPECS)
        for block_type in BLOCKS:
            specs.extend(block_type.parameter_specs())
        return specs

    @classmethod
    def from_params(cls, params: Mapping[str, Any] | None = None, seed: int | None = None,
                    where: str = '') -> 'CantileverPlant':
        return cls(params, seed=seed, where=where)

    @classmethod
    def warm_up(cls, params: Mapping[str, Any] | None = None) -> None:
        """Step a scratch plant of ``params`` once: the first call of each numba kernel
        loads it from the cache (~10 ms a kernel; the first of a process also sets numba
        up, ~0.6 s), which must not hit a lockstep's first sample. bringup does it before
        it forks its nodes, so that each starts with them loaded."""
        scratch = cls(params)
        scratch.step(0.0, finger_position=0.0, tip_force=0.0)
        scratch.measure()

    @classmethod
    def from_file(cls, path, node: str = 'cantilever', overrides: Mapping | None = None,
                  seed: int | None = None) -> 'CantileverPlant':
        """Plant from a params file's ``node`` section (node-only entries ignored)."""
        params = load_params_file(path, node)
        params.update(overrides or {})
        return cls(params, seed=seed, where=str(path))

    @property
    def params(self) -> dict[str, Any]:
        """All plant parameters in effect (flat, dotted)."""
        return dict(self.config.params)

    @property
    def sample_period(self) -> float:
        return self.config.sample_period

    @property
    def time(self) -> float:
        return float(self._z[K.Z_TIME])

    @property
    def in_contact(self) -> bool:
        return bool(self._z[K.Z_CONTACT] > 0.5)

    @property
    def paired(self) -> bool:
        """The finger's tip is simulated here (``paired_finger``): the finger input of
        :meth:`step` is then its piezo's static deflection psi_f, m."""
        return self.config['paired_finger'].enabled

    @property
    def finger_tip(self) -> float:
        """The finger's tip position at the current time, m (see ``SimResult.finger``)."""
        return float(self._row[K.O_FINGER, 0])

    # --- the front end alone (a paired finger's own piezo) -----------------------------
    def actuate(self, voltage: float) -> float:
        """Hold ``voltage`` (V) over one period through the piezo's front end only
        (delay, amplifier, hysteresis, creep, thermal gain) and move the clock on; returns
        the static deflection psi held over the period, m. For a finger whose tip another
        plant simulates (``paired_finger``): its mechanics here are not stepped."""
        if not math.isfinite(voltage):
            raise InputError(f'non-finite plant input: voltage={voltage}')
        c = self.config
        return K.actuate_only(c.p, self._z, self._dbuf, float(voltage))

    def sense(self, deflection: float) -> PlantSample:
        """The sensors' reading of a tip deflection ``deflection`` (m) given from outside
        (the paired finger's tip, simulated by the force cantilever): one noise draw, as
        :meth:`step`'s measurement. Only for a plant without second mode or acquisition
        latency (their states would not follow the given deflection)."""
        z = self._z
        z[K.Z_MECH] = deflection
        z[K.Z_MECH + 1:K.Z_MECH + 6] = 0.0
        return self._measure_now()

    # --- state ------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> PlantSample:
        """Back to rest at t = 0 (object touching when gap = 0); returns the first sample."""
        if seed is not None and seed_range(seed):
            raise InputError(f'seed: {seed_range(seed)}, got {seed!r}')
        self.seed = int(self.config.general['seed'] if seed is None else seed)
        self._noise_f = NoiseStream(self.seed, 0)
        self._noise_d = NoiseStream(self.seed, 1)
        z = np.zeros(K.Z_SIZE)
        obj = self.config['object']
        z[K.Z_CONTACT] = 1.0 if (obj.present and obj['gap'] <= 0.0) else 0.0
        z[K.Z_QG] = -obj['gap']
        if self.config['paired_finger'].enabled:
            z[K.Z_MECH + 4] = -obj['gap']      # the finger's tip at rest, minus the gap
        self._z = z
        self._dbuf = np.zeros(max(1, int(self.config.p[K.P_DELAY_N])))
        return self._measure_now()

    def _noise_draws(self):
        """(force, deflection) noise draw functions: a sensor with ``noise_std`` 0 draws
        nothing (a stream advances only while its sensor is noisy, in every path alike)."""
        p = self.config.p
        return (self._noise_f.next if p[K.P_F_NOISE] != 0.0 else _no_noise,
                self._noise_d.next if p[K.P_D_NOISE] != 0.0 else _no_noise)

    def _noise_arrays(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` (force, deflection) noise draws (zeros for a noiseless sensor)."""
        p = self.config.p
        return (self._noise_f.take(n) if p[K.P_F_NOISE] != 0.0 else np.zeros(n),
                self._noise_d.take(n) if p[K.P_D_NOISE] != 0.0 else np.zeros(n))

    def _measure_now(self) -> PlantSample:
        """Take the current time's measurement (the sensors' states, one noise draw each)
        and return it."""
        c = self.config
        draw_f, draw_d = self._noise_draws()
        K.measure(c.p, c.wv, self._z, draw_f(), draw_d(), self._row, 0)
        return self.measure()

    def measure(self) -> PlantSample:
        """The measurement at the current time (taken once per sample; no new noise)."""
        r = self._row[:, 0]
        return PlantSample(t=self.time, force=float(r[K.O_FORCE]),
                           deflection=float(r[K.O_DEFL]),
                           force_true=float(r[K.O_FORCE_TRUE]),
                           deflection_true=float(r[K.O_DEFL_TRUE]),
                           in_contact=bool(r[K.O_CONTACT] > 0.5), voltage=float(r[K.O_VOLTAGE]),
                           psi=float(r[K.O_PSI]))

    def step(self, voltage: float, finger_position: float = 0.0,
             tip_force: float = 0.0) -> PlantSample:
        """Hold ``voltage`` (V) over one period; returns the measurement at the new time.

        ``finger_position`` (m) moves the object toward the tip (:attr:`paired`: it is
        the finger piezo's static deflection psi_f, m, and the tip is simulated);
        ``tip_force`` (N) is an external load at the tip (the weight test). Non-finite
        inputs are refused.
        """
        if not (math.isfinite(voltage) and math.isfinite(finger_position)
                and math.isfinite(tip_force)):
            raise InputError(f'non-finite plant input: voltage={voltage}, '
                             f'finger_position={finger_position}, tip_force={tip_force}')
        c = self.config
        K.advance(c.p, c.phi_f, c.gam_f, c.phi_c, c.gam_c, c.kz, c.ku, c.wv, c.phi_o, c.sub,
                  c.phi_os, self._z, self._dbuf, self._work, float(voltage),
                  float(finger_position), float(tip_force))
        return self._measure_now()

    def simulate(self, voltage: Sequence[float] | np.ndarray,
                 finger_position: Sequence[float] | np.ndarray | None = None,
                 tip_force: Sequence[float] | np.ndarray | None = None) -> SimResult:
        """Run a whole signal from the current state; sample k is taken before voltage k.

        Returns arrays of ``len(voltage)`` samples at t_k; afterwards the plant stands at
        t_N with the next measurement available from :meth:`measure`.
        """
        u = np.ascontiguousarray(voltage, dtype=float)
        n = u.size
        q = self._input(finger_position, n, 'finger_position')
        f = self._input(tip_force, n, 'tip_force')
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(q)) and np.all(np.isfinite(f))):
            raise InputError('non-finite plant input in the voltage, finger_position or '
                             'tip_force signal')
        out = np.empty((K.O_SIZE, n + 1))
        t = self.time + self.sample_period * np.arange(n)
        out[:, :1] = self._row
        c = self.config
        noise_f, noise_d = self._noise_arrays(n)
        K.run(c.p, c.phi_f, c.gam_f, c.phi_c, c.gam_c, c.kz, c.ku, c.wv, c.phi_o, c.sub,
              c.phi_os, self._z, self._dbuf, self._work, u, q, f, noise_f, noise_d, out)
        self._row = out[:, n:].copy()
        return SimResult.from_columns(t, out[:, :n], self.params)

    def start_run(self, n: int) -> 'PlantRun':
        """A run of ``n`` periods driven one sample at a time (closed loops): the same
        kernel and output layout as :meth:`simulate`, without per-sample objects."""
        return PlantRun(self, n)

    @staticmethod
    def _input(values, n: int, name: str) -> np.ndarray:
        if values is None:
            return np.zeros(n)
        arr = np.ascontiguousarray(values, dtype=float)
        if arr.shape != (n,):
            raise InputError(f'{name}: expected {n} samples like the voltage, got {arr.size}')
        return arr

    def reconfigure(self, changes: Mapping[str, Any], where: str = '') -> None:
        """Apply changed parameters while keeping the state; invalid ones raise InputError
        and leave the plant untouched."""
        merged = self.params
        merged.update(changes)
        new = PlantConfig(merged, where)
        old_delay = int(self.config.p[K.P_DELAY_N])
        self.config = new
        n_delay = int(new.p[K.P_DELAY_N])
        if n_delay != old_delay:
            self._dbuf = np.full(max(1, n_delay), self._z[K.Z_UPREV])
            self._z[K.Z_DELAY_I] = 0.0
        if not new['object'].present:
            self._z[K.Z_CONTACT] = 0.0
            self._z[K.Z_FM] = 0.0


class PlantRun:
    """``n`` periods of a plant driven sample by sample, recorded like :meth:`simulate`.

    Usage: ``y = run.force(k)`` (measured at t_k), ``run.step(k, u_k)``, ...,
    ``result = run.finish()``. Stepping the plant through a run is identical, sample for
    sample, to ``plant.simulate`` with the same inputs.
    """

    def __init__(self, plant: CantileverPlant, n: int):
        self.plant = plant
        self.n = int(n)
        self.out = np.empty((K.O_SIZE, self.n + 1))
        self.out[:, :1] = plant._row
        self.t0 = plant.time
        self._next_f, self._next_d = plant._noise_draws()

    def force(self, k: int) -> float:
        """Measured force at t_k, N."""
        return self.out[K.O_FORCE, k]

    def deflection(self, k: int) -> float:
        """Measured deflection at t_k, m."""
        return self.out[K.O_DEFL, k]

    def finger_tip(self, k: int) -> float:
        """The finger's tip position at t_k, m (paired: simulated)."""
        return self.out[K.O_FINGER, k]

    def step(self, k: int, voltage: float, finger_position: float = 0.0,
             tip_force: float = 0.0) -> float:
        """Hold ``voltage`` over period k; returns the measured force at t_(k+1), N."""
        plant = self.plant
        c = plant.config
        K.advance(c.p, c.phi_f, c.gam_f, c.phi_c, c.gam_c, c.kz, c.ku, c.wv, c.phi_o, c.sub,
                  c.phi_os, plant._z, plant._dbuf, plant._work, voltage, finger_position,
                  tip_force)
        K.measure(c.p, c.wv, plant._z, self._next_f(), self._next_d(), self.out, k + 1)
        return self.out[K.O_FORCE, k + 1]

    def finish(self, steps: int | None = None) -> SimResult:
        """The recorded samples t_0 .. t_(steps-1) (default: all n); the plant keeps the
        measurement at t_steps as its current one."""
        steps = self.n if steps is None else int(steps)
        self.plant._row = self.out[:, steps:steps + 1].copy()
        t = self.t0 + self.plant.sample_period * np.arange(steps)
        return SimResult.from_columns(t, self.out[:, :steps], self.plant.params)
