"""Recordings of the reference device, written as rosbag2 bags by ``rosbags``.

Identification experiments (the paper's Section III, in its order): a slow 0.1 Hz,
+-50 V sine (Fig. 10), a held voltage step (Fig. 12), and the weight test at U = 0 with
20.72 mN hung at the tip (Fig. 11). The load is recorded on ``cantilever/tip_load``, or
only seen by the force sensor, or not recorded at all (the user passes
``--weight-force``). Test recordings: a multisine, a slow sine, a long hold, each with a
free tip or pressing an object.

Bags follow DESIGN.md's contract: ``cantilever/voltage`` and ``cantilever/deflection``
(std_msgs/Float64), ``cantilever/force`` (geometry_msgs/WrenchStamped, ``force.x``, header
stamp = sample time), optional ``cantilever/tip_load`` (Float64), ``/clock``. Log time is
the sim time (``time_base='sim'``), or, as ``ros2 bag record`` writes them, the
wall-clock receive time with jitter while the force's header stamps keep the sim time
(``time_base='wall'``).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .reference_device import WEIGHT_FORCE, ReferenceDevice

FS = 10000.0


@dataclass
class Program:
    """A commanded experiment: voltage and tip load per output sample, named windows."""

    voltage: np.ndarray
    tip_load: np.ndarray
    windows: dict = field(default_factory=dict)   #: name -> (t0, t1) s
    sample_rate: float = FS

    @property
    def duration(self) -> float:
        return self.voltage.size / self.sample_rate


class _Builder:
    def __init__(self, fs: float = FS):
        self.fs = fs
        self.u: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.windows: dict = {}
        self.n = 0

    def add(self, u: np.ndarray, load: float | np.ndarray = 0.0, name: str | None = None):
        u = np.asarray(u, float)
        f = np.broadcast_to(np.asarray(load, float), u.shape).copy()
        if name:
            self.windows[name] = (self.n / self.fs, (self.n + u.size) / self.fs)
        self.u.append(u)
        self.f.append(f)
        self.n += u.size

    def hold(self, value: float, seconds: float, load: float = 0.0, name=None):
        self.add(np.full(int(round(seconds * self.fs)), float(value)), load, name)

    def program(self) -> Program:
        return Program(np.concatenate(self.u), np.concatenate(self.f), self.windows,
                       self.fs)


def calibration_program(sine: bool = True, hold: float = 10.0, weight: bool = True,
                        step_voltage: float = 30.0, sine_amplitude: float = 50.0,
                        sine_frequency: float = 0.1, sine_periods: int = 2,
                        fs: float = FS) -> Program:
    """The paper's identification experiments in one recording.

    Parameters
    ----------
    sine : bool
        Include the slow sine (``sine_periods`` periods of ``sine_frequency`` Hz,
        +-``sine_amplitude`` V, starting and ending at 0 V).
    hold : float
        Duration (s) the step to ``step_voltage`` V is held (then back to 0 V).
    weight : bool
        Include the weight test: U = 0, 20.72 mN hung for 1.5 s, then removed.
    """
    b = _Builder(fs)
    b.hold(0.0, 0.5)
    if sine:
        n = int(round(sine_periods / sine_frequency * fs))
        t = np.arange(n) / fs
        b.add(sine_amplitude * np.sin(2 * np.pi * sine_frequency * t), name='sine')
        b.hold(0.0, 2.0)
    b.hold(step_voltage, hold, name='step')
    b.hold(0.0, 1.5)
    if weight:
        b.hold(0.0, 1.5, load=WEIGHT_FORCE, name='weight')
        b.hold(0.0, 1.0)
    return b.program()


#: tones of the test multisine (Hz); a device's second mode is put on one of them
MULTISINE_TONES = (1.0, 3.0, 7.0, 15.0, 31.0, 63.0, 125.0, 250.0, 500.0, 700.0, 1000.0,
                   1500.0, 2200.0, 3100.0, 4100.0)


def multisine(duration: float, rms: float, seed: int = 0, tones=MULTISINE_TONES,
              fs: float = FS, ramp: float = 0.2) -> np.ndarray:
    """Multisine (V): ``tones`` with random phases, amplitudes falling as f^-0.3, scaled
    to ``rms`` V, faded in over ``ramp`` s."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * fs))) / fs
    tones = np.asarray(tones, float)
    amp = tones ** -0.3
    u = np.zeros_like(t)
    for f, a in zip(tones, amp):
        u += a * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    u *= rms / np.sqrt(np.mean(u ** 2))
    fade = np.clip(t / ramp, 0.0, 1.0) if ramp > 0 else 1.0
    return u * fade


def test_program(kind: str, duration: float | None = None, seed: int = 0,
                 fs: float = FS) -> Program:
    """A test recording.

    ``kind``: ``multisine`` (free tip, 0 V +- multisine), ``slow_sine`` (0.5 Hz +-40 V),
    ``long_hold`` (30 V held, then 10 V), ``object_multisine`` (pressing: 30 V +
    multisine), ``object_staircase`` (pressing: levels 10-50 V with a small multisine),
    ``object_hold`` (pressing: 30 V held).
    """
    b = _Builder(fs)
    if kind == 'multisine':
        d = duration or 4.0
        b.hold(0.0, 0.2)
        b.add(multisine(d, 12.0, seed, fs=fs), name='test')
    elif kind == 'slow_sine':
        d = duration or 6.0
        t = np.arange(int(round(d * fs))) / fs
        b.hold(0.0, 0.2)
        b.add(40.0 * np.sin(2 * np.pi * 0.5 * t), name='test')
    elif kind == 'long_hold':
        d = duration or 20.0
        b.hold(0.0, 0.5)
        b.hold(30.0, 0.6 * d, name='test')
        b.hold(10.0, 0.4 * d)
    elif kind in ('object_multisine', 'object_staircase', 'object_hold'):
        d = duration or 4.0
        ramp = np.linspace(0.0, 30.0, int(0.3 * fs))
        b.hold(0.0, 0.1)
        b.add(ramp)
        if kind == 'object_multisine':
            b.add(30.0 + multisine(d, 6.0, seed, fs=fs), name='test')
        elif kind == 'object_staircase':
            levels = (30.0, 10.0, 50.0, 20.0, 40.0)
            per = d / len(levels)
            small = multisine(d, 2.0, seed, fs=fs, ramp=0.0)
            n = int(round(per * fs))
            u = np.concatenate([np.full(n, lv) for lv in levels])
            b.add(u + small[:u.size], name='test')
        else:
            b.hold(30.0, d, name='test')
    else:
        raise ValueError(f'unknown test recording {kind!r}')
    return b.program()


def record(device: ReferenceDevice, program: Program) -> dict[str, np.ndarray]:
    """The device's signals under ``program`` (see :meth:`ReferenceDevice.run`)."""
    return device.run(program.voltage, program.tip_load)


# --- bag writing ---------------------------------------------------------------------
_F64_HEAD = b'\x00\x01\x00\x00'


def _float64(x: float) -> bytes:
    return _F64_HEAD + struct.pack('<d', x)


def write_bag(path, signals: dict, *, force: bool = True, tip_load: bool = False,
              time_base: str = 'sim', seed: int = 0, wall_start: float = 1.7e9,
              jitter: float = 200e-6, clock_every: int = 10, namespace: str = '',
              start_time: float = 0.0) -> Path:
    """Write ``signals`` (from :func:`record`) as a rosbag2 bag (MCAP) with ``rosbags``.

    Parameters
    ----------
    force, tip_load : bool
        Record ``cantilever/force`` / ``cantilever/tip_load``.
    time_base : {'sim', 'wall'}
        Log time = sim time (``start_time + t``), or wall clock ``wall_start + t`` plus a
        uniform receive jitter of up to ``jitter`` s per message (``ros2 bag record``);
        header stamps of the force and ``/clock`` always carry the sim time.
    clock_every : int
        Write ``/clock`` every that many samples.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    path = Path(path)
    t = np.asarray(signals['t'], float) + start_time
    n = t.size
    prefix = ('/' + namespace.strip('/')) if namespace else ''
    names = ['voltage', 'deflection'] + (['force'] if force else []) \
        + (['tip_load'] if tip_load else [])
    Wst = ts.types['geometry_msgs/msg/WrenchStamped']
    template = bytearray(ts.serialize_cdr(
        Wst(header=ts.types['std_msgs/msg/Header'](
            stamp=ts.types['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
            frame_id='force_cantilever_tip'),
            wrench=ts.types['geometry_msgs/msg/Wrench'](
                force=ts.types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0),
                torque=ts.types['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0))),
        'geometry_msgs/msg/WrenchStamped'))
    fx_at = len(template) - 48
    Clk = ts.types['rosgraph_msgs/msg/Clock']
    Time = ts.types['builtin_interfaces/msg/Time']
    rng = np.random.default_rng(seed)
    stamp_ns = np.round(t * 1e9).astype(np.int64)
    if time_base == 'sim':
        log = {k: stamp_ns for k in names + ['clock']}
    elif time_base == 'wall':
        base = int(round(wall_start * 1e9))
        log = {k: base + stamp_ns + rng.integers(0, int(jitter * 1e9) + 1, n)
               for k in names + ['clock']}
    else:
        raise ValueError(f'time_base: sim or wall, got {time_base!r}')
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for k in names:
            typ = ('geometry_msgs/msg/WrenchStamped' if k == 'force'
                   else 'std_msgs/msg/Float64')
            conns[k] = writer.add_connection(f'{prefix}/cantilever/{k}', typ, typestore=ts)
        conns['clock'] = writer.add_connection('/clock', 'rosgraph_msgs/msg/Clock',
                                               typestore=ts)
        # all messages in log-time order, as a recorder writes them
        rows = []
        for i, k in enumerate(names):
            rows.append((log[k], np.full(n, i), np.arange(n)))
        kc = np.arange(0, n, clock_every)
        rows.append((log['clock'][kc], np.full(kc.size, len(names)), kc))
        all_log = np.concatenate([r[0] for r in rows])
        all_src = np.concatenate([r[1] for r in rows])
        all_k = np.concatenate([r[2] for r in rows])
        order = np.lexsort((all_src, all_log))
        vals = {k: np.asarray(signals[k], float).tolist() for k in names}
        keys = names + ['clock']
        cl = [conns[k] for k in keys]
        logl, srcl, kl = all_log[order].tolist(), all_src[order].tolist(), all_k[order].tolist()
        stl = stamp_ns.tolist()
        for lg, src, k in zip(logl, srcl, kl):
            name = keys[src]
            if name == 'force':
                ns = stl[k]
                struct.pack_into('<iI', template, 4, ns // 1_000_000_000,
                                 ns % 1_000_000_000)
                struct.pack_into('<d', template, fx_at, vals['force'][k])
                writer.write(cl[src], lg, bytes(template))
            elif name == 'clock':
                ns = stl[k]
                writer.write(cl[src], lg, ts.serialize_cdr(
                    Clk(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)),
                    'rosgraph_msgs/msg/Clock'))
            else:
                writer.write(cl[src], lg, _float64(vals[name][k]))
    return path
