"""Simulated identification recordings with known parameters (tests and benchmark).

- :func:`draw_parameters`: a cantilever drawn at random within +-``spread`` of the paper's
  values (alpha_o, alpha_e through the Bouc-Wen calibration; sp, a, b directly; creep
  gains and time constants around the simulator's defaults), seeded;
- :func:`true_slopes`: the quadrilateral slopes of that cantilever's noise-free 0.1 Hz,
  +-50 V loop (what alpha_o and alpha_e mean, Eq. 10);
- :func:`write_rosbags_bag`: the same signals written by an independent writer
  (``rosbags``, MCAP storage) the way ``ros2 bag record`` stores them: wall-clock log
  times with receive jitter, header stamps carrying the sample time, ``/clock``.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from piezo_force_control.physics.dynamics import PAPER_A, PAPER_ALPHA_E, PAPER_ALPHA_O, PAPER_B, PAPER_SP
from piezo_force_control.ident.bouc_wen_calibration import calibrate_bouc_wen, simulate_loop
from piezo_force_control.ident.quadrilateral import quadrilateral_slopes


def draw_parameters(seed: int, spread: float = 0.3, noise_scale: float = 1.0
                    ) -> tuple[dict[str, Any], dict[str, float]]:
    """(plant params, targets) of a cantilever drawn within +-``spread`` of the paper's.

    The Bouc-Wen dp and alpha are calibrated (at 1 kHz, where the rate-independent loop is
    the same) so that the loop has the drawn alpha_o and alpha_e.
    """
    rng = np.random.default_rng(seed)

    def draw(x):
        return float(x * rng.uniform(1 - spread, 1 + spread))

    targets = {'alpha_o': draw(PAPER_ALPHA_O), 'alpha_e': draw(PAPER_ALPHA_E),
               'sp': draw(PAPER_SP), 'a': draw(PAPER_A), 'b': draw(PAPER_B)}
    creep = {'creep.gains': [draw(1.0e-8), draw(1.5e-8)],
             'creep.time_constants': [draw(2.0), draw(20.0)]}
    base = {'dynamics.sp': targets['sp'], 'dynamics.a': targets['a'],
            'dynamics.b': targets['b'], **creep}
    cal = calibrate_bouc_wen(targets['alpha_o'], targets['alpha_e'],
                             base_params={**base, 'sample_rate': 1000.0})
    params = dict(base)
    params.update(cal.as_params())
    params.update({'hysteresis.enabled': True, 'creep.enabled': True,
                   'deflection_sensor.noise_std': 5e-9 * noise_scale,
                   'force_sensor.noise_std': 2e-6 * noise_scale})
    return params, targets


def true_slopes(params: Mapping[str, Any], amplitude: float = 50.0,
                frequency: float = 0.1) -> tuple[float, float]:
    """(alpha_o, alpha_e) m/V of the noise-free loop of the plant with ``params``."""
    u, d = simulate_loop(params, amplitude, frequency)
    fit = quadrilateral_slopes(u, d)
    return fit.alpha_o, fit.alpha_e


def write_rosbags_bag(path, t, signals: Mapping[str, np.ndarray], *, seed: int = 0,
                      wall_start: float = 1.7e9, wall_rate: float = 1.0,
                      jitter: float = 50e-6, namespace: str = '') -> None:
    """Write a bag with ``rosbags`` (MCAP storage) as ``ros2 bag record`` would.

    Parameters
    ----------
    t : array
        Sample times (s, sim time).
    signals : mapping
        ``voltage``, ``deflection``, ``tip_load`` (Float64) and ``force`` (WrenchStamped,
        stamp = sample time); missing ones are skipped.
    wall_start, wall_rate, jitter : float
        Log time = ``wall_start + wall_rate * t + U(0, jitter)`` (s), per message.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    F64 = ts.types['std_msgs/msg/Float64']
    Wst = ts.types['geometry_msgs/msg/WrenchStamped']
    Hdr = ts.types['std_msgs/msg/Header']
    Time = ts.types['builtin_interfaces/msg/Time']
    Vec = ts.types['geometry_msgs/msg/Vector3']
    Wr = ts.types['geometry_msgs/msg/Wrench']
    Clk = ts.types['rosgraph_msgs/msg/Clock']
    rng = np.random.default_rng(seed)
    t = np.asarray(t, dtype=float)
    prefix = ('/' + namespace.strip('/')) if namespace else ''
    topics = {'voltage': 'cantilever/voltage', 'deflection': 'cantilever/deflection',
              'force': 'cantilever/force', 'tip_load': 'cantilever/tip_load'}

    def stamp(x):
        ns = int(round(x * 1e9))
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for name in ('voltage', 'deflection', 'tip_load'):
            if name in signals:
                conns[name] = writer.add_connection(f'{prefix}/{topics[name]}',
                                                    'std_msgs/msg/Float64', typestore=ts)
        if 'force' in signals:
            conns['force'] = writer.add_connection(f'{prefix}/{topics["force"]}',
                                                   'geometry_msgs/msg/WrenchStamped',
                                                   typestore=ts)
        clock = writer.add_connection('/clock', 'rosgraph_msgs/msg/Clock', typestore=ts)
        rosout = writer.add_connection('/rosout_like', 'std_msgs/msg/String', typestore=ts)
        writer.write(rosout, int(wall_start * 1e9),
                     ts.serialize_cdr(ts.types['std_msgs/msg/String'](data='hello'),
                                      'std_msgs/msg/String'))
        log = {name: wall_start + wall_rate * t + rng.uniform(0.0, jitter, t.size)
               for name in list(conns) + ['clock']}
        # write in log-time order, as a recorder does
        order_names = list(log)
        all_log = np.concatenate([log[n] for n in order_names])
        all_src = np.concatenate([np.full(t.size, i) for i, _ in enumerate(order_names)])
        all_k = np.concatenate([np.arange(t.size) for _ in order_names])
        order = np.argsort(all_log, kind='stable')
        for j in order:
            name = order_names[all_src[j]]
            k = int(all_k[j])
            log_ns = int(round(all_log[j] * 1e9))
            if name == 'clock':
                data = ts.serialize_cdr(Clk(clock=stamp(t[k])), 'rosgraph_msgs/msg/Clock')
                writer.write(clock, log_ns, data)
            elif name == 'force':
                msg = Wst(header=Hdr(stamp=stamp(t[k]), frame_id='force_cantilever_tip'),
                          wrench=Wr(force=Vec(x=float(signals['force'][k]), y=0.0, z=0.0),
                                    torque=Vec(x=0.0, y=0.0, z=0.0)))
                writer.write(conns[name], log_ns,
                             ts.serialize_cdr(msg, 'geometry_msgs/msg/WrenchStamped'))
            else:
                writer.write(conns[name], log_ns,
                             ts.serialize_cdr(F64(data=float(signals[name][k])),
                                              'std_msgs/msg/Float64'))
