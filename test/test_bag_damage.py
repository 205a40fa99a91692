"""Damaged bags: cut at random offsets, corrupt chunks, torn crash-safe writes; the reader
returns what is readable (strict: one line saying so) and repair_bag makes every tool read
the bag again."""
import mmap
import re
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from piezo_force_control.bag import BagWriter, read_bag, repair_bag
from piezo_force_control.bag import _scan
from piezo_force_control.errors import InputError

N = 12_000


def make_bag(path, chunk_size=16 * 1024):
    t = np.arange(N) * 1e-4
    with BagWriter(path, chunk_size=chunk_size) as bag:
        bag.write_float64_series('/cantilever/voltage', t, np.arange(N) * 0.5)
        bag.write_wrench_force_series('/cantilever/force', t, np.arange(N) * 1e-6, 'tip')
    return path


def chunk_table(mcap_file):
    """[(record_end, {topic: count})] of the intact file's chunks, from its summary."""
    with open(mcap_file, 'rb') as stream:
        mm = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        scan = _scan.scan(str(mcap_file), mm)
        assert scan.from_summary
        rows = []
        for chunk in scan.chunks:
            counts = {scan.channels[cid][1]: nbytes // 16 for cid, (_, nbytes) in
                      chunk.index.items()}
            rows.append((chunk.record_end, counts))
        mm.close()
    return rows


def expected_after_cut(rows, cut):
    out = {}
    for end, counts in rows:
        if end <= cut:
            for topic, n in counts.items():
                out[topic] = out.get(topic, 0) + n
    return out


def check_values(rec):
    """Every message read is the one written at its time (no garbage from the cut)."""
    for topic, scale in (('/cantilever/voltage', 0.5), ('/cantilever/force', 1e-6)):
        data = rec.topics.get(topic)
        if data is None or not data.count:
            continue
        k = data.log_time_ns // 100_000
        assert np.array_equal(data.values, k * scale)
        assert len(np.unique(k)) == k.size


def read_with_rosbags(bag):
    from rosbags.highlevel import AnyReader
    counts = {}
    with AnyReader([Path(bag)]) as reader:
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        declared = {c.topic: c.msgcount for c in reader.connections}
    return counts, declared


def read_with_mcap(mcap_file):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    counts = {}
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, channel, _, _ in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def rosbag2_record_version(mcap_file):
    """Version in the ``rosbag2`` metadata record, which ``ros2 bag info x.mcap`` needs."""
    from mcap.reader import make_reader
    with open(mcap_file, 'rb') as stream:
        records = [m for m in make_reader(stream).iter_metadata() if m.name == 'rosbag2']
    return yaml.safe_load(records[-1].metadata['serialized_metadata'])['version']


def test_cut_at_random_offsets_gives_the_complete_chunks(tmp_path):
    intact = make_bag(tmp_path / 'intact')
    mcap_file = intact / 'intact_0.mcap'
    rows = chunk_table(mcap_file)
    assert len(rows) > 30
    size = mcap_file.stat().st_size
    rng = np.random.default_rng(7)
    cuts = sorted(int(c) for c in rng.integers(200, size - 1, 6)) + [rows[10][0], size - 20]
    for cut in cuts:
        bag = tmp_path / f'cut{cut}'
        shutil.copytree(intact, bag)
        mcap = bag / 'intact_0.mcap'
        with open(mcap, 'r+b') as stream:
            stream.truncate(cut)
        expected = expected_after_cut(rows, cut)
        rec = read_bag(bag)
        assert rec.problems, cut
        assert {t: rec.counts.get(t, 0) for t in expected} == expected
        assert sum(rec.counts.values()) == sum(expected.values())
        check_values(rec)
        with pytest.raises(InputError) as err:
            read_bag(bag, strict=True)
        message = str(err.value)
        assert '\n' not in message and message.startswith(str(mcap))
        good = sum(1 for end, _ in rows if end <= cut)
        assert f'truncated after {good} of ~' in message or f'truncated after {good} ' in \
            message
        total = re.search(r'of ~(\d+) chunks', message)
        if total and good > 3:
            assert abs(int(total.group(1)) - len(rows)) <= max(2, len(rows) // 10)
        if expected.get('/cantilever/voltage'):
            assert f'readable: cantilever/voltage {expected["/cantilever/voltage"]} msgs, ' \
                   f't=0..' in message

        # repair: every tool reads the bag again, with exactly the readable messages
        report = repair_bag(bag)
        assert report.repaired and report.messages == sum(expected.values())
        again = read_bag(bag, strict=True)
        assert again.counts == {t: expected.get(t, 0) for t in again.counts}
        check_values(again)
        counts, declared = read_with_rosbags(bag)
        assert counts == {t: n for t, n in expected.items() if n}
        assert {t: n for t, n in declared.items() if n} == counts
        assert read_with_mcap(mcap) == counts
        assert rosbag2_record_version(mcap) == 9
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert info['message_count'] == sum(expected.values())
        assert repair_bag(bag).repaired is False                  # idempotent


def test_corrupt_chunk_in_the_middle_is_skipped_and_reported(tmp_path):
    bag = make_bag(tmp_path / 'bag')
    mcap = bag / 'bag_0.mcap'
    rows = chunk_table(mcap)
    victim_end = rows[5][0]
    data = bytearray(mcap.read_bytes())
    data[victim_end - 100:victim_end - 90] = b'\xff' * 10      # inside chunk 5's payload
    mcap.write_bytes(bytes(data))
    rec = read_bag(bag)
    lost = rows[5][1]
    assert len(rec.problems) == 1 and 'unreadable' in rec.problems[0]
    for topic, n in lost.items():
        assert rec.counts[topic] == N - n
    check_values(rec)
    with pytest.raises(InputError, match=r'bag_0.mcap: chunk at byte \d+ unreadable: .*; '
                                         r'readable: cantilever/voltage'):
        read_bag(bag, strict=True)
    report = repair_bag(bag)
    assert report.files[0].chunks_dropped == 1
    counts, _ = read_with_rosbags(bag)
    assert counts == {t: N - lost.get(t, 0) for t in ('/cantilever/voltage',
                                                      '/cantilever/force')}


def test_garbage_after_magic_and_empty_file(tmp_path):
    bag = make_bag(tmp_path / 'bag')
    mcap = bag / 'bag_0.mcap'
    head = mcap.read_bytes()[:30]
    mcap.write_bytes(head + b'\x99' * 200)
    rec = read_bag(bag)
    assert rec.topics == {} and rec.problems
    with pytest.raises(InputError, match=r'bag_0.mcap: .*corrupt data at byte \d+'):
        read_bag(bag, strict=True)
    mcap.write_bytes(b'')
    with pytest.raises(InputError, match='empty file'):
        read_bag(bag)


def test_crash_safe_bag_is_readable_after_every_chunk(tmp_path):
    """Snapshots taken between writes are what a SIGKILL at that moment leaves."""
    out = tmp_path / 'rec'
    writer = BagWriter(out, crash_safe=True, chunk_size=8 * 1024, flush_interval_s=None)
    assert not (tmp_path / 'rec.partial').exists()
    snapshots = []
    hdr = b'\x00\x01\x00\x00'
    for k in range(6000):
        writer.write_raw('/cantilever/voltage', 'std_msgs/msg/Float64',
                         hdr + struct.pack('<d', k * 0.5), k * 100_000)
        if k == 3:
            writer.write_raw('/clock', 'rosgraph_msgs/msg/Clock', hdr + b'\x00' * 8, 0)
        if k % 1500 == 1499:
            snap = tmp_path / f'snap{k}'
            shutil.copytree(out, snap)
            snapshots.append((snap, writer.flushed_count, writer.chunk_count))
    writer.close()
    for snap, flushed, chunks in snapshots:
        assert chunks > 5
        rec = read_bag(snap, strict=True)          # no damage at all, not even repairable
        assert sum(rec.counts.values()) == flushed
        check_values(rec)
        counts, declared = read_with_rosbags(snap)
        assert sum(counts.values()) == flushed and declared == counts
        assert sum(read_with_mcap(next(snap.glob('*.mcap'))).values()) == flushed
        assert rosbag2_record_version(next(snap.glob('*.mcap'))) == 9
        assert repair_bag(snap).repaired is False
    final = read_bag(out, strict=True)
    assert final.counts == {'/cantilever/voltage': 6000, '/clock': 1}


def test_torn_provisional_summary_write_is_repaired(tmp_path):
    """A kill in the middle of the one write that replaces the provisional summary."""
    out = tmp_path / 'rec'
    writer = BagWriter(out, crash_safe=True, chunk_size=8 * 1024, flush_interval_s=None)
    hdr = b'\x00\x01\x00\x00'
    states = []
    k = 0
    while len(states) < 2:
        writer.write_raw('/cantilever/voltage', 'std_msgs/msg/Float64',
                         hdr + struct.pack('<d', k * 0.5), k * 100_000)
        k += 1
        if writer.chunk_count >= 4 and (not states or writer.chunk_count > states[-1][2]):
            states.append(((out / 'rec_0.mcap').read_bytes(), writer._data_end,
                           writer.chunk_count, writer.flushed_count))
    writer.abort()
    (before, data_end, _, flushed_before), (after, _, _, _) = states
    rng = np.random.default_rng(3)
    for x in sorted(rng.integers(1, len(after) - data_end, 5)):
        torn = after[:data_end + x] + before[data_end + x:]
        bag = tmp_path / f'torn{x}'
        shutil.copytree(out, bag)
        (bag / 'rec_0.mcap').write_bytes(torn)
        rec = read_bag(bag)
        assert sum(rec.counts.values()) >= flushed_before
        check_values(rec)
        repair_bag(bag)
        counts, _ = read_with_rosbags(bag)
        assert counts['/cantilever/voltage'] >= flushed_before
        assert read_bag(bag, strict=True).counts == counts


def test_cut_inside_the_message_indexes_of_a_mixed_chunk(tmp_path):
    """Streamed chunks hold both topics; a cut between their message index records must
    not lose the channel whose index is gone."""
    out = tmp_path / 'mixed'
    hdr = b'\x00\x01\x00\x00'
    with BagWriter(out, chunk_size=8 * 1024) as writer:
        for k in range(4000):
            writer.write_raw('/cantilever/voltage', 'std_msgs/msg/Float64',
                             hdr + struct.pack('<d', k * 0.5), k * 100_000)
            sec, nsec = divmod(k * 100_000, 10 ** 9)
            writer.write_raw('/cantilever/force', 'geometry_msgs/msg/WrenchStamped',
                             hdr + struct.pack('<iII', sec, nsec, 4) + b'tip\x00'
                             + struct.pack('<6d', k * 1e-6, 0, 0, 0, 0, 0), k * 100_000)
    mcap = out / 'mixed_0.mcap'
    with open(mcap, 'rb') as stream:
        mm = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        chunks = _scan.scan(str(mcap), mm).chunks
        mm.close()
    victim = chunks[7]
    assert len(victim.index) == 2
    second_index = max(p for p, _ in victim.index.values()) - 15     # its record start
    with open(mcap, 'r+b') as stream:
        stream.truncate(second_index + 5)
    rec = read_bag(out)
    for cid, topic in ((1, 'cantilever/voltage'), (2, 'cantilever/force')):
        assert rec[topic].count == sum(c.index[cid][1] // 16 for c in chunks[:8])
    check_values(rec)


def test_crash_safe_series_writes_keep_summary_and_metadata_consistent(tmp_path):
    out = tmp_path / 'cs'
    writer = BagWriter(out, crash_safe=True, chunk_size=4096)
    t = np.arange(3000) * 1e-4
    writer.write_float64_series('/cantilever/voltage', t, np.arange(3000) * 0.5)
    snap = tmp_path / 'snap'
    shutil.copytree(out, snap)
    writer.write_clock_series(t)
    writer.close()
    counts, declared = read_with_rosbags(snap)
    assert counts == declared == {'/cantilever/voltage': 3000}
    info = yaml.safe_load((snap / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 3000
    assert read_bag(out, strict=True).counts == {'/cantilever/voltage': 3000, '/clock': 3000}
