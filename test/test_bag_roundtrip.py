"""BagWriter -> read_bag round trips, and the bag as rosbags and the mcap tools see it."""
import glob
import os
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from piezo_force_control.bag import BagWriter, message_definition, read_bag
from piezo_force_control.errors import InputError

CDR_LE = b'\x00\x01\x00\x00'


def contract_bag(path, n=20_000, compression='zstd', chunk_size=64 * 1024, frame='tip'):
    """A bag with the contract's topics on a 10 kHz grid; returns the signals written."""
    t = np.arange(n) * 1e-4
    sig = {
        'voltage': 30 * np.sin(2 * np.pi * 5 * t),
        'force': 8e-3 * (1 - np.exp(-t / 2e-3)),
        'deflection': 1e-6 * np.cos(t),
        'reference': np.full(n, 8e-3),
    }
    sig['voltage'][7] = np.nan            # NaN samples pass through
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as bag:
        bag.write_clock_series(t)
        bag.write_float64_series('/cantilever/voltage', t, sig['voltage'])
        bag.write_wrench_force_series('/cantilever/force', t, sig['force'], frame_id=frame)
        bag.write_float64_series('/cantilever/deflection', t, sig['deflection'])
        bag.write_float64_series('/force/reference', t, sig['reference'])
    return t, sig


@pytest.mark.parametrize('compression', ['zstd', 'lz4', ''])
def test_series_round_trip_is_exact(tmp_path, compression):
    t, sig = contract_bag(tmp_path / 'bag', compression=compression)
    rec = read_bag(tmp_path / 'bag')
    assert rec.problems == [] and rec.skipped == {}
    t_ns = np.arange(t.size, dtype=np.int64) * 100_000
    volt = rec['cantilever/voltage']
    assert volt.msg_type == 'std_msgs/msg/Float64' and volt.stamp_ns is None
    assert np.array_equal(volt.log_time_ns, t_ns)
    assert np.isnan(volt.values[7]) and np.count_nonzero(np.isnan(volt.values)) == 1
    assert np.array_equal(volt.values, sig['voltage'], equal_nan=True)
    force = rec['cantilever/force']
    assert force.frame_id == 'tip'
    assert np.array_equal(force.stamp_ns, t_ns) and np.array_equal(force.time_ns, t_ns)
    assert np.array_equal(force.values, sig['force'])
    assert np.array_equal(force.fields['force_x'], sig['force'])
    assert not force.fields['force_y'].any() and not force.fields['torque_z'].any()
    assert np.array_equal(rec['deflection'].values, sig['deflection'])
    assert np.array_equal(rec['/force/reference'].values, sig['reference'])
    clock = rec['/clock']
    assert np.array_equal(clock.fields['clock_ns'], t_ns)
    assert np.allclose(clock.values, t, rtol=0, atol=1e-12)
    assert rec.counts == {k: t.size for k in rec.types}


@pytest.mark.parametrize('frame', ['', 'a', 'force_cantilever_tip', 'x' * 13])
def test_wrench_frame_id_padding(tmp_path, frame):
    t = np.array([0.0, 1.5, 2 ** 31 - 2.0])                # seconds up to the int32 limit
    fx = np.array([1.0, -2.0, 3.0])
    with BagWriter(tmp_path / 'b') as bag:
        bag.write_wrench_force_series('f', t, fx, frame, fz=[4.0, 5.0, 6.0],
                                      torque=[[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    rec = read_bag(tmp_path / 'b')['f']
    assert rec.frame_id == frame
    assert np.array_equal(rec.stamp_ns, np.rint(t * 1e9).astype(np.int64))
    assert np.array_equal(rec.values, fx)
    assert np.array_equal(rec.fields['force_z'], [4.0, 5.0, 6.0])
    assert np.array_equal(rec.fields['torque_y'], [2.0, 5.0, 8.0])


def test_streaming_and_series_agree(tmp_path):
    """write_raw of hand-serialized CDR reads back like the vectorized writer."""
    n = 3000
    t_ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 100_000
    values = np.linspace(-1, 1, n)
    with BagWriter(tmp_path / 'raw', chunk_size=4096) as bag:
        for k in range(n):
            bag.write_raw('/cantilever/voltage', 'std_msgs/msg/Float64',
                          CDR_LE + struct.pack('<d', values[k]), int(t_ns[k]))
            sec, nsec = divmod(int(t_ns[k]), 10 ** 9)
            bag.write_raw('/cantilever/force', 'geometry_msgs/msg/WrenchStamped',
                          CDR_LE + struct.pack('<iII', sec, nsec, 4) + b'tip\x00'
                          + struct.pack('<6d', values[k], 0, 0, 0, 0, 0), int(t_ns[k]) + 7)
        assert bag.chunk_count > 10
    rec = read_bag(tmp_path / 'raw')
    assert np.array_equal(rec['cantilever/voltage'].log_time_ns, t_ns)
    assert np.array_equal(rec['cantilever/voltage'].values, values)
    force = rec['cantilever/force']
    assert np.array_equal(force.stamp_ns, t_ns) and np.array_equal(force.log_time_ns, t_ns + 7)
    assert np.array_equal(force.values, values)


def test_opens_with_rosbags_anyreader(tmp_path):
    from rosbags.highlevel import AnyReader
    t, sig = contract_bag(tmp_path / 'bag')
    with AnyReader([Path(tmp_path / 'bag')]) as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            '/clock': ('rosgraph_msgs/msg/Clock', t.size),
            '/cantilever/voltage': ('std_msgs/msg/Float64', t.size),
            '/cantilever/force': ('geometry_msgs/msg/WrenchStamped', t.size),
            '/cantilever/deflection': ('std_msgs/msg/Float64', t.size),
            '/force/reference': ('std_msgs/msg/Float64', t.size)}
        assert reader.start_time == 0 and reader.end_time == (t.size - 1) * 100_000 + 1
        force = [(ts, reader.deserialize(raw, c.msgtype)) for c, ts, raw in
                 reader.messages([c for c in reader.connections
                                  if c.topic == '/cantilever/force'])]
    assert [ts for ts, _ in force] == list(range(0, t.size * 100_000, 100_000))
    assert [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for _, m in force] == \
        [ts for ts, _ in force]
    assert np.array_equal([m.wrench.force.x for _, m in force], sig['force'])
    assert {m.header.frame_id for _, m in force} == {'tip'}


def test_opens_with_mcap_reader_and_ros2_decoder(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    t, sig = contract_bag(tmp_path / 'bag', n=5000)
    (mcap_file,) = glob.glob(str(tmp_path / 'bag' / '*.mcap'))
    assert os.path.basename(mcap_file) == 'bag_0.mcap'
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == 5 * t.size
        assert summary.statistics.message_start_time == 0
        assert summary.statistics.message_end_time == (t.size - 1) * 100_000
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {'rosgraph_msgs/msg/Clock', 'std_msgs/msg/Float64',
                                'geometry_msgs/msg/WrenchStamped'}
        wrench = schemas['geometry_msgs/msg/WrenchStamped']
        assert wrench.encoding == 'ros2msg'
        assert wrench.data.decode() == message_definition(wrench.name).text
        for name in ('MSG: geometry_msgs/Wrench', 'MSG: geometry_msgs/Vector3',
                     'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time'):
            assert name in wrench.data.decode()
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable' and qos[0]['history'] == 'unknown'
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        volts = [(m.log_time, d.data) for _, c, m, d in reader.iter_decoded_messages(
            topics=['/cantilever/voltage'])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert [lt for lt, _ in volts] == list(range(0, t.size * 100_000, 100_000))
    assert np.array_equal([v for _, v in volts], sig['voltage'], equal_nan=True)
    inner = yaml.safe_load(meta['rosbag2']['serialized_metadata'])
    assert inner['version'] == 9 and inner['message_count'] == 5 * t.size


def test_metadata_yaml_is_jazzy_version_9(tmp_path):
    t, _ = contract_bag(tmp_path / 'bag', n=1000)
    text = (tmp_path / 'bag' / 'metadata.yaml').read_text()
    info = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy' and info['custom_data'] is None
    assert info['relative_file_paths'] == ['bag_0.mcap']
    assert info['duration'] == {'nanoseconds': 999 * 100_000}
    assert info['message_count'] == 5000 == info['files'][0]['message_count']
    topic = info['topics_with_message_count'][1]
    assert topic['message_count'] == 1000
    meta = topic['topic_metadata']
    assert meta['name'] == '/cantilever/voltage' and meta['serialization_format'] == 'cdr'
    assert meta['type_description_hash'] == \
        'RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a'
    assert meta['offered_qos_profiles'][0]['deadline'] == {'sec': 9223372036,
                                                           'nsec': 854775807}
    assert 'compression_format: ""' in text and 'custom_data: ~' in text
    assert '    - topic_metadata:\n        name: /clock\n' in text


def test_diagnostics_and_other_types_are_registered_with_full_schemas(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    Diag = store.types['diagnostic_msgs/msg/DiagnosticArray']
    Status = store.types['diagnostic_msgs/msg/DiagnosticStatus']
    KeyValue = store.types['diagnostic_msgs/msg/KeyValue']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    msg = Diag(Header(Time(3, 4), 'x'), [Status(1, 'lockstep', 'ok', 'sim',
                                                [KeyValue('timeouts', '0')])])
    raw = bytes(store.serialize_cdr(msg, Diag.__msgtype__))
    with BagWriter(tmp_path / 'd') as bag:
        bag.write_raw('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', raw, 5)
        bag.write_raw('/chatter', 'std_msgs/String', CDR_LE + b'\x03\x00\x00\x00hi\x00', 6)
    rec = read_bag(tmp_path / 'd')
    assert rec.skipped == {'/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
                           '/chatter': 'std_msgs/msg/String'}
    assert rec.counts == {'/diagnostics': 1, '/chatter': 1} and rec.topics == {}
    with AnyReader([Path(tmp_path / 'd')]) as reader:
        got = [reader.deserialize(r, c.msgtype) for c, _, r in reader.messages()]
    assert got[0].status[0].values[0].value == '0' and got[1].data == 'hi'


def test_atomic_writer_leaves_nothing_on_error_and_refuses_existing(tmp_path):
    out = tmp_path / 'bag'
    with pytest.raises(RuntimeError):
        with BagWriter(out) as bag:
            bag.write_float64_series('x', [0.0, 1.0], [1.0, 2.0])
            assert (tmp_path / 'bag.partial').is_dir() and not out.exists()
            raise RuntimeError('boom')
    assert list(tmp_path.iterdir()) == []
    out.mkdir()
    with pytest.raises(InputError, match='already exists'):
        BagWriter(out)
    with BagWriter(out, overwrite=True) as bag:
        bag.write_float64_series('x', [0.0], [1.0])
    assert read_bag(out)['x'].count == 1


@pytest.mark.parametrize('call,needle', [
    (lambda b: b.write_float64_series('x', [0.0, -1.0], [1, 2]), 'must be >= 0'),
    (lambda b: b.write_float64_series('x', [0.0, 1.0], [1.0]), '1 values for 2 times'),
    (lambda b: b.write_float64_series('x', [0.0, np.inf], [1, 2]), 'finite'),
    (lambda b: b.write_raw('x', 'not a type', b'', 0), 'expected pkg/msg/Name'),
    (lambda b: b.write_raw('x', 'nope_msgs/msg/Nothing', b'', 0), 'no .msg definition'),
    (lambda b: (b.write_float64_series('x', [0.0], [1.0]),
                b.write_clock_series([0.0], topic='x')), 'already recorded as'),
    (lambda b: (b.write_float64_series('x', [0.0, 2.0], [1.0, 1.0]),
                b.write_float64_series('x', [1.0], [2.0])), 'x: already holds 2 messages'),
])
def test_bad_writer_input_is_a_one_line_input_error(tmp_path, call, needle):
    bag = BagWriter(tmp_path / 'b')
    with pytest.raises(InputError, match=needle) as err:
        call(bag)
    assert '\n' not in str(err.value)
    bag.abort()
    assert not (tmp_path / 'b').exists() and not (tmp_path / 'b.partial').exists()


def test_names_written_without_leading_slash_resolve_both_ways(tmp_path):
    with BagWriter(tmp_path / 'b') as bag:
        bag.write_float64_series('cantilever/voltage', [0.0, 1e-4], [1.0, 2.0])
        bag.write_float64_series('/gripper1/cantilever/voltage', [0.0], [3.0])
    rec = read_bag(tmp_path / 'b', topics=['/cantilever/voltage'])
    assert list(rec.topics) == ['cantilever/voltage']
    assert rec.skipped == {'/gripper1/cantilever/voltage': 'std_msgs/msg/Float64'}
    with pytest.raises(InputError, match='ambiguous'):
        read_bag(tmp_path / 'b', topics=['cantilever/voltage'])
    assert read_bag(tmp_path / 'b', namespace='/gripper1',
                    topics=['cantilever/voltage'])['gripper1/cantilever/voltage'].values[0] == 3
