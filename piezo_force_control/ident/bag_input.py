"""A recording (rosbag2 directory or bare .mcap) -> the signals on one uniform grid.

Topics (relative names; a namespaced bag matches by suffix, or give ``namespace``):

| signal     | topic                   | type                        | unit |
|------------|-------------------------|-----------------------------|------|
| voltage    | ``cantilever/voltage``    | std_msgs/Float64            | V    |
| deflection | ``cantilever/deflection`` | std_msgs/Float64            | m    |
| force      | ``cantilever/force``      | geometry_msgs/WrenchStamped | N (``force.x``) |
| tip load   | ``cantilever/tip_load``   | std_msgs/Float64            | N (weight test) |

Voltage and deflection are required; force and tip load are optional. Time base rules:
:mod:`~piezo_force_control.ident.timebase`.
"""
from __future__ import annotations

import numpy as np

from ..bag import read_bag
from ..errors import InputError
from ..contract import TIP_LOAD
from .timebase import UniformRecording, time_map, to_uniform

DEFAULT_TOPICS = {'voltage': 'cantilever/voltage', 'deflection': 'cantilever/deflection',
                  'force': 'cantilever/force', 'tip_load': TIP_LOAD.name}
REQUIRED = ('voltage', 'deflection')


def load_recording(path, topics: dict[str, str] | None = None, namespace: str | None = None,
                   allow_damaged: bool = False) -> UniformRecording:
    """Read the bag and put its signals on one uniform grid.

    Raises
    ------
    InputError
        Missing or unreadable file, a damaged bag (unless ``allow_damaged``: then the
        readable part is used and the damage noted), a required topic absent (the message
        lists the topics there are), a topic of the wrong type.
    """
    names = dict(DEFAULT_TOPICS)
    names.update({k: v for k, v in (topics or {}).items() if v})
    # list the topics first (nothing decoded), then decode only the ones used
    listing = read_bag(path, topics=[], strict=not allow_damaged)
    full_names: dict[str, str] = {}
    for signal, topic in names.items():
        try:
            full_names[signal] = listing.resolve(topic, namespace)
        except InputError:
            if signal in REQUIRED:
                raise
    wanted = ['/' + n.lstrip('/') for n in full_names.values()]
    if 'force' not in full_names and '/clock' in {'/' + t.lstrip('/') for t in listing.types}:
        wanted.append('/clock')
    bag = read_bag(path, topics=wanted, strict=not allow_damaged)
    notes = [f'bag damaged, readable part used: {p}' for p in bag.problems]
    data = {}
    for signal, full in full_names.items():
        if full not in bag.topics:
            raise InputError(f'{bag.path}: topic {full} has type {bag.types.get(full)}, '
                             f'not decodable here (expected std_msgs/msg/Float64 or '
                             f'geometry_msgs/msg/WrenchStamped)')
        td = bag.topics[full]
        expected_stamped = signal == 'force'
        if expected_stamped != (td.stamp_ns is not None):
            want = 'geometry_msgs/msg/WrenchStamped' if expected_stamped else \
                'std_msgs/msg/Float64'
            raise InputError(f'{bag.path}: topic {full}: type {td.msg_type}, expected {want}')
        if td.count == 0:
            if signal in REQUIRED:
                raise InputError(f'{bag.path}: topic {full} has no readable messages '
                                 f'(readable: {bag.summary()})')
            continue
        data[signal] = td
    # time base: map Float64 log times onto the sample-time line when they differ
    ref = data.get('force')
    if ref is None or ref.count < 4:
        clock = bag.get('/clock')
        if clock is not None and clock.count >= 4:
            ref_log, ref_stamp = clock.log_time, clock.values
        else:
            ref_log = ref_stamp = None
    else:
        ref_log, ref_stamp = ref.log_time, ref.stamp
    mapping = None
    if ref_log is not None:
        period = float(np.median(np.diff(ref_stamp))) if ref_stamp.size > 1 else 0.0
        offset = np.abs(ref_log - ref_stamp)
        if period > 0 and float(np.median(offset)) > 10 * period:
            mapping, kind = time_map(ref_log, ref_stamp, period)
            notes.append(f'log times are not sample times (median offset '
                         f'{float(np.median(ref_log - ref_stamp)):.6g} s): Float64 topics '
                         f'mapped onto the stamps ({kind} map)')
    channels = {}
    for signal in list(data):
        td = data.pop(signal)
        if td.stamp_ns is not None:
            t = td.stamp
        else:
            t = td.log_time
            if mapping is not None:
                t = mapping(t)
        channels[signal] = (t, td.values)
        del td
    bag.topics.clear()
    del ref, ref_log, ref_stamp
    rec = to_uniform(channels, source=str(bag.path), notes=notes)
    rec.t0 = float(rec.t0)
    return rec
