"""read_bag on bags this package did not write: rosbags' Writer (as `ros2 bag record` would
produce: wall-clock log times, jitter, extra topics, namespaces, zstd) and mcap's own Writer
(lz4, split files, unchunked, no message index)."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from piezo_force_control.bag import read_bag
from piezo_force_control.bag.metadata import TopicEntry, bag_info, write_metadata
from piezo_force_control.errors import InputError

WALL0 = 1_733_990_400_123_456_789          # an epoch time in ns, like ros2 bag record


def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def recorded_like_ros2_bag(path, n=4000, ns='/gripper1', seed=1, compress=True):
    """A bag as `ros2 bag record` writes it, via rosbags' independent writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    store = typestore()
    T = store.types
    rng = np.random.default_rng(seed)
    t_sample = WALL0 + np.arange(n, dtype=np.int64) * 100_000
    # uneven sampling: a few dropped samples and a 2 ms stall
    keep = np.ones(n, bool)
    keep[rng.choice(n, 40, replace=False)] = False
    t_sample[n // 2:] += 2_000_000
    t_sample = t_sample[keep]
    # 20..400 us latency; one publisher's messages still arrive in order (DDS)
    jitter = rng.integers(20_000, 400_000, t_sample.size)
    jitter = np.maximum.accumulate(t_sample + jitter) + np.arange(t_sample.size) - t_sample
    force = 8e-3 * np.tanh(np.arange(t_sample.size) / 300.0)
    volt = 30.0 * np.sin(np.arange(t_sample.size) / 50.0)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        c_force = writer.add_connection(f'{ns}/cantilever/force',
                                        'geometry_msgs/msg/WrenchStamped', typestore=store)
        c_volt = writer.add_connection(f'{ns}/cantilever/voltage', 'std_msgs/msg/Float64',
                                       typestore=store)
        c_log = writer.add_connection('/rosout', 'rcl_interfaces/msg/Log', typestore=store)
        c_tf = writer.add_connection('/tf', 'tf2_msgs/msg/TFMessage', typestore=store)
        c_diag = writer.add_connection('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                                       typestore=store)
        Time = T['builtin_interfaces/msg/Time']
        Header = T['std_msgs/msg/Header']
        V3 = T['geometry_msgs/msg/Vector3']
        events = []
        for k, ts in enumerate(t_sample):
            stamp = Time(int(ts // 10 ** 9), int(ts % 10 ** 9))
            wrench = T['geometry_msgs/msg/WrenchStamped'](
                Header(stamp, 'force_tip'),
                T['geometry_msgs/msg/Wrench'](V3(force[k], 0.0, 0.0), V3(0.0, 0.0, 0.0)))
            events.append((int(ts + jitter[k]), c_force,
                           store.serialize_cdr(wrench, wrench.__msgtype__)))
            events.append((int(ts + jitter[k] // 2), c_volt, store.serialize_cdr(
                T['std_msgs/msg/Float64'](volt[k]), 'std_msgs/msg/Float64')))
            if k % 500 == 0:
                log = T['rcl_interfaces/msg/Log'](stamp, 20, 'node', f'step {k}', 'f.py', 'fn', 1)
                events.append((int(ts + 10), c_log, store.serialize_cdr(log, log.__msgtype__)))
                diag = T['diagnostic_msgs/msg/DiagnosticArray'](Header(stamp, ''), [])
                events.append((int(ts + 20), c_diag, store.serialize_cdr(diag, diag.__msgtype__)))
                tf = T['tf2_msgs/msg/TFMessage']([])
                events.append((int(ts + 30), c_tf, store.serialize_cdr(tf, tf.__msgtype__)))
        events.sort(key=lambda e: e[0])          # receive order
        for log_time, conn, raw in events:
            writer.write(conn, log_time, bytes(raw))
    return {'stamp': t_sample, 'log_force': t_sample + jitter,
            'log_volt': t_sample + jitter // 2, 'force': force, 'volt': volt}


@pytest.mark.parametrize('compress', [True, False])
def test_rosbags_written_bag_with_extra_topics_and_wall_clock(tmp_path, compress):
    truth = recorded_like_ros2_bag(tmp_path / 'rec', compress=compress)
    rec = read_bag(tmp_path / 'rec', topics=['cantilever/force', 'cantilever/voltage'])
    assert rec.problems == []
    force = rec['cantilever/force']
    assert force.name == '/gripper1/cantilever/force'
    assert np.array_equal(force.stamp_ns, truth['stamp'])          # sample time, exact
    assert np.array_equal(force.log_time_ns, truth['log_force'])   # wall-clock receive time
    assert np.array_equal(force.values, truth['force'])
    assert force.frame_id == 'force_tip'
    volt = rec['cantilever/voltage']
    assert np.array_equal(volt.log_time_ns, truth['log_volt'])
    assert np.array_equal(volt.values, truth['volt'])
    assert rec.skipped == {'/rosout': 'rcl_interfaces/msg/Log', '/tf': 'tf2_msgs/msg/TFMessage',
                           '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    assert rec.counts['/rosout'] == 8 and rec.counts['/gripper1/cantilever/force'] == 3960
    # all decodable topics by default; the bare .mcap reads the same
    (mcap_file,) = (tmp_path / 'rec').glob('*.mcap')
    bare = read_bag(mcap_file)
    assert set(bare.topics) == {'/gripper1/cantilever/force', '/gripper1/cantilever/voltage'}
    assert np.array_equal(bare['cantilever/force'].values, truth['force'])


def test_namespaced_topics_resolve_by_suffix_and_ambiguity_is_an_error(tmp_path):
    recorded_like_ros2_bag(tmp_path / 'g1', n=300, ns='/gripper1')
    rec = read_bag(tmp_path / 'g1')
    assert rec['cantilever/force'].count == rec['gripper1/cantilever/force'].count
    assert rec.resolve('/gripper1/cantilever/force') == '/gripper1/cantilever/force'
    with pytest.raises(InputError, match="no topic '/cantilever/force'"):
        rec.resolve('/cantilever/force')          # absolute names match exactly
    # two grippers in one bag
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = typestore()
    with Writer(tmp_path / 'two', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for k, ns in enumerate(('/gripper1', '/gripper2')):
            conn = writer.add_connection(f'{ns}/cantilever/voltage', 'std_msgs/msg/Float64',
                                         typestore=store)
            for j in range(5):
                writer.write(conn, j, bytes(store.serialize_cdr(
                    store.types['std_msgs/msg/Float64'](10.0 * k + j), 'std_msgs/msg/Float64')))
    with pytest.raises(InputError) as err:
        read_bag(tmp_path / 'two', topics=['cantilever/voltage'])
    message = str(err.value)
    assert 'ambiguous' in message and '/gripper1/cantilever/voltage' in message \
        and '/gripper2/cantilever/voltage' in message and '\n' not in message
    two = read_bag(tmp_path / 'two', topics=['cantilever/voltage'], namespace='gripper2')
    assert list(two.topics) == ['/gripper2/cantilever/voltage']
    assert np.array_equal(two['cantilever/voltage'].values, 10.0 + np.arange(5))
    both = read_bag(tmp_path / 'two', namespace='/gripper1')
    assert both['cantilever/voltage'].name == '/gripper1/cantilever/voltage'
    assert 'cantilever/voltage' in both
    assert both.resolve('cantilever/voltage', '/gripper2') == '/gripper2/cantilever/voltage'


def test_missing_topic_lists_the_topics_there_are(tmp_path):
    recorded_like_ros2_bag(tmp_path / 'rec', n=100)
    with pytest.raises(InputError) as err:
        read_bag(tmp_path / 'rec', topics=['cantilever/deflection'])
    message = str(err.value)
    assert message.startswith(str(tmp_path / 'rec'))
    assert "no topic 'cantilever/deflection'" in message and '\n' not in message
    for topic in ('/gripper1/cantilever/force', '/gripper1/cantilever/voltage', '/rosout',
                  '/tf', '/diagnostics'):
        assert topic in message


def _mcap_file(path, topic_values, compression, chunked=True, message_index=True,
               chunk_size=4096):
    """An .mcap written by mcap's Writer, Float64 topics {topic: (log_ns, values)}."""
    from mcap.writer import CompressionType, IndexType, Writer
    from piezo_force_control.bag import message_definition
    store = typestore()
    index = IndexType.ALL if message_index else IndexType.CHUNK
    with open(path, 'wb') as stream:
        writer = Writer(stream, chunk_size=chunk_size, use_chunking=chunked,
                        compression=getattr(CompressionType, compression.upper()),
                        index_types=index)
        writer.start(profile='ros2', library='mcap-python')
        sid = writer.register_schema('std_msgs/msg/Float64', 'ros2msg',
                                     message_definition('std_msgs/msg/Float64').text.encode())
        channels = {topic: writer.register_channel(topic, 'cdr', sid,
                                                   {'offered_qos_profiles': ''})
                    for topic in topic_values}
        events = sorted((int(t), topic, float(v)) for topic, (ts, vs) in topic_values.items()
                        for t, v in zip(ts, vs))
        for seq, (t, topic, v) in enumerate(events):
            raw = bytes(store.serialize_cdr(store.types['std_msgs/msg/Float64'](v),
                                            'std_msgs/msg/Float64'))
            writer.add_message(channels[topic], log_time=t, data=raw, publish_time=t,
                               sequence=seq)
        writer.finish()


@pytest.mark.parametrize('compression,chunked,message_index', [
    ('lz4', True, True), ('zstd', True, False), ('none', False, False)])
def test_mcap_python_writer_files(tmp_path, compression, chunked, message_index):
    n = 3000
    t = np.cumsum(np.random.default_rng(4).integers(90_000, 110_000, n))   # jittered period
    data = {'/cantilever/voltage': (t, np.sin(t * 1e-6)),
            '/cantilever/deflection': (t + 50, np.cos(t * 1e-6))}
    _mcap_file(tmp_path / 'x.mcap', data, compression, chunked, message_index)
    rec = read_bag(tmp_path / 'x.mcap')
    assert rec.problems == []
    for topic, (ts, vs) in data.items():
        assert np.array_equal(rec[topic].log_time_ns, ts)
        assert np.array_equal(rec[topic].values, vs)


def test_split_bag_listed_in_metadata_is_read_in_order(tmp_path):
    bag = tmp_path / 'split'
    bag.mkdir()
    t = np.arange(6000, dtype=np.int64) * 100_000 + WALL0
    v = np.arange(6000) * 0.25
    files, counts = [], 0
    for k in range(3):
        sl = slice(2000 * k, 2000 * (k + 1))
        name = f'split_{k}.mcap'
        _mcap_file(bag / name, {'/force/reference': (t[sl], v[sl])}, 'zstd')
        files.append({'path': name, 'start_ns': int(t[sl][0]), 'end_ns': int(t[sl][-1]),
                      'count': 2000})
    write_metadata(bag, bag_info(files, [TopicEntry('/force/reference', 'std_msgs/msg/Float64',
                                                    6000)], int(t[0]), int(t[-1])))
    rec = read_bag(bag)
    assert [Path(f).name for f in rec.files] == ['split_0.mcap', 'split_1.mcap', 'split_2.mcap']
    assert np.array_equal(rec['force/reference'].log_time_ns, t)
    assert np.array_equal(rec['force/reference'].values, v)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    info['relative_file_paths'].append('split_3.mcap')          # listed but missing
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}))
    partial = read_bag(bag)
    assert partial['force/reference'].count == 6000
    assert any('split_3.mcap' in p and 'missing' in p for p in partial.problems)
    with pytest.raises(InputError, match='split_3.mcap: listed in metadata.yaml but missing'):
        read_bag(bag, strict=True)


def test_not_a_bag_is_a_one_line_error(tmp_path):
    with pytest.raises(InputError, match='no such bag'):
        read_bag(tmp_path / 'nothing')
    (tmp_path / 'junk.mcap').write_bytes(b'PK\x03\x04 this is a zip')
    with pytest.raises(InputError, match=r'junk.mcap: not an MCAP file'):
        read_bag(tmp_path / 'junk.mcap')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(InputError, match='no .mcap file'):
        read_bag(tmp_path / 'empty')


def test_file_compressed_bag_and_unsupported_storage(tmp_path):
    """``ros2 bag record --compression-mode file`` leaves ``<name>.mcap.zstd``."""
    import zstandard
    n = 500
    t = np.arange(n, dtype=np.int64) * 100_000
    bag = tmp_path / 'fc'
    bag.mkdir()
    _mcap_file(tmp_path / 'plain.mcap', {'/cantilever/voltage': (t, t * 1e-9)}, 'none')
    (bag / 'fc_0.mcap.zstd').write_bytes(
        zstandard.ZstdCompressor().compress((tmp_path / 'plain.mcap').read_bytes()))
    info = bag_info([{'path': 'fc_0.mcap.zstd', 'start_ns': 0, 'end_ns': int(t[-1]),
                      'count': n}],
                    [TopicEntry('/cantilever/voltage', 'std_msgs/msg/Float64', n)], 0,
                    int(t[-1]), compression_format='zstd', compression_mode='FILE')
    write_metadata(bag, info)
    rec = read_bag(bag, strict=True)
    assert np.array_equal(rec['cantilever/voltage'].values, t * 1e-9)
    info['storage_identifier'] = 'sqlite3'
    write_metadata(bag, info)
    with pytest.raises(InputError, match="storage 'sqlite3' is not supported"):
        read_bag(bag)
