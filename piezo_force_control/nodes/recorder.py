"""``recorder``: writes chosen topics into a rosbag2 bag directory (metadata.yaml + .mcap).

A thin adapter around :class:`piezo_force_control.bag.BagWriter` in crash-safe mode: raw
(serialized CDR) subscriptions hand their bytes straight to ``BagWriter.write_raw``; nothing
is deserialized on the hot path. zstd (or lz4, or no) chunk compression, ``ros2msg``
schemas, ``cdr`` encoding: ``ros2 bag info``, ``rosbags``, the ``mcap`` reader, Foxglove and
:func:`~piezo_force_control.bag.read_bag` read the result.

Topics
    ``topics`` (relative names resolve in the node's namespace and follow ``-r`` remaps;
    default: the package's six contract topics plus ``/clock`` and ``/diagnostics``), or
    every visible topic with ``all_topics``. The graph is re-scanned every
    ``discovery_interval`` s, so topics that appear later are picked up; the type is the one
    the graph reports (a topic with several types takes the first and warns).

Log time
    The node clock: wall time, or with ``use_sim_time`` the sim time of the latest
    ``/clock`` message. The recorder reads ``/clock`` itself, on its own reliable raw
    subscription, instead of through rclpy's TimeSource (a second, best-effort,
    deserializing /clock subscription at the loop rate): the time is then updated in the
    same callback order as the recording, so every /clock message is logged at exactly its
    own time and a sample published after ``/clock`` t_k is logged at t_k. Before the first
    /clock message the sim time is 0. This relies on the samples of different publishers
    arriving in the order they were sent, which DDS does not promise: a sample that the
    transport drops is re-sent only after its writer's next heartbeat, and every later
    sample of that writer waits for it (measured: one topic 0.25-0.6 s late, its samples
    logged at a stale sim time). Deep shared-memory buffers on both sides prevent those
    drops (:data:`FASTDDS_PROFILE_XML`, applied to the recorder's own participant; give it
    to the publishing nodes with :func:`write_fastdds_profile`). Stamped messages keep
    their exact sample time in ``header.stamp`` in any case.

QoS (documented choice)
    Reliable, volatile, keep-last with ``queue_depth`` (default 10000: 1 s of a 10 kHz topic,
    while a chunk is compressed and written in the callback thread, a few ms). A reliable
    reader never loses a sample to the network; keep-last with a deep queue bounds the
    memory a stalled recorder can take (keep-all would grow until the publishers block).
    As ``ros2 bag record`` does, the profile adapts to the publishers found when the topic
    is subscribed: best effort if any of them is best effort (a reliable reader would not
    match it), transient-local if all of them are. The publishers' own history must be
    deep enough too: a reliable keep-last writer overwrites what the recorder has not
    acknowledged yet, so a sample dropped by the transport is lost for good if the writer
    published more than its depth before the re-send (depth 10 at 10 kHz: 1 ms). (The
    middleware's message-lost event is not used: with the Jazzy
    wheels' Fast DDS 2.14 it deadlocks a reader that really loses samples,
    ros2/rmw_fastrtps#890.)

Safety
    The bag is written in place and stays readable at all times: a SIGKILL loses at most
    the chunk being filled (``chunk_size`` bytes, or ``flush_interval`` s of data). SIGINT /
    SIGTERM drain the subscriptions' queues and finalize the bag. An ``output`` that exists
    is refused (exit code 2, one line). Message counts per topic are logged at shutdown and
    published on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every
    ``diagnostics_period`` s.

Parameters are read at start-up; runtime changes are refused (restart the recorder).
"""
from __future__ import annotations

import importlib
import os
import struct
import tempfile
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rcl_interfaces.msg import SetParametersResult

from .. import contract
from ..bag import BagWriter, DEFAULT_CHUNK_SIZE
from ..bag.msgdefs import normalize_type
from ..errors import InputError
from ..fastdds import FASTDDS_PROFILE_ENV, own_profile_wanted, write_fastdds_profile
from ..params import ParamSpec, non_negative, one_of, positive
from ._params import add_param_validator, declare_params
from ..errors import one_line
from ._running import request_shutdown, run_node

#: The contract's recorded topics but ``grasp/phase`` and ``grasp/result`` (which only
#: bringup's grasp runs add): the lockstep data (relative names), ``/clock`` and ``/diagnostics``.
DEFAULT_TOPICS = [topic.name for topic in contract.RECORDED_TOPICS
                  if topic not in (contract.GRASP_PHASE, contract.GRASP_RESULT)]


def _at_least_one(value) -> str | None:
    return None if value else 'must name at least one topic'


def _integer_at_least(minimum: int) -> Callable:
    def check(value) -> str | None:
        return None if value >= minimum else f'must be >= {minimum}'
    return check


PARAMS = [
    ParamSpec('output', '', '',
              'bag directory to create (must not exist); empty: rosbag2_YYYY_MM_DD-HH_MM_SS '
              'in the working directory'),
    ParamSpec('topics', list(DEFAULT_TOPICS), '',
              'topics to record; relative names resolve in the node namespace',
              (_at_least_one,)),
    ParamSpec('all_topics', False, '',
              'record every topic in the graph (hidden ones excepted) instead of `topics`'),
    ParamSpec('compression', 'zstd', '', 'MCAP chunk compression: zstd, lz4 or none',
              (one_of('zstd', 'lz4', 'none'),)),
    ParamSpec('compression_level', 3, '1', 'zstd (1..22) or lz4 level',
              (_integer_at_least(0),)),
    ParamSpec('chunk_size', DEFAULT_CHUNK_SIZE, 'B',
              'uncompressed bytes per chunk: what a SIGKILL can lose at most',
              (_integer_at_least(1024),)),
    ParamSpec('flush_interval', 1.0, 's',
              'close a chunk once it is this old, so a SIGKILL loses at most this much '
              'time (0: by size only)', (non_negative,)),
    ParamSpec('queue_depth', 10000, '1', 'subscription history depth (keep-last) per topic',
              (_integer_at_least(1),)),
    ParamSpec('discovery_interval', 0.5, 's', 'period of the graph scan for new topics',
              (positive,)),
    ParamSpec('diagnostics_period', 1.0, 's', 'period of the /diagnostics status',
              (positive,)),
]

_RELIABILITY_NAMES = {ReliabilityPolicy.RELIABLE: 'reliable',
                      ReliabilityPolicy.BEST_EFFORT: 'best_effort'}
_DURABILITY_NAMES = {DurabilityPolicy.VOLATILE: 'volatile',
                     DurabilityPolicy.TRANSIENT_LOCAL: 'transient_local'}
_LIVELINESS_NAMES = {LivelinessPolicy.AUTOMATIC: 'automatic',
                     LivelinessPolicy.MANUAL_BY_TOPIC: 'manual_by_topic'}
_CLOCK_LE = struct.Struct('<iI')
_CLOCK_BE = struct.Struct('>iI')


def import_message(msg_type: str):
    """The Python class of ``pkg/msg/Name`` (InputError if its package is not installed)."""
    pkg, namespace, name = normalize_type(msg_type).split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{namespace}'), name)
    except (ImportError, AttributeError):
        raise InputError(f'message type {msg_type}: not importable (is {pkg} installed?)') \
            from None


def clock_ns(cdr: bytes) -> int:
    """The time (ns) in a serialized ``rosgraph_msgs/Clock`` (CDR, either byte order)."""
    sec, nsec = (_CLOCK_LE if cdr[1] & 1 else _CLOCK_BE).unpack_from(cdr, 4)
    return sec * 1_000_000_000 + nsec


def _duration(value) -> dict:
    ns = int(getattr(value, 'nanoseconds', 0))
    sec, nsec = divmod(ns, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def offered_profile(qos) -> dict:
    """A publisher's offered QoS as rosbag2 stores it (discovery reports no history/depth)."""
    return {'history': 'unknown', 'depth': 0,
            'reliability': _RELIABILITY_NAMES.get(qos.reliability, 'unknown'),
            'durability': _DURABILITY_NAMES.get(qos.durability, 'unknown'),
            'deadline': _duration(qos.deadline), 'lifespan': _duration(qos.lifespan),
            'liveliness': _LIVELINESS_NAMES.get(qos.liveliness, 'unknown'),
            'liveliness_lease_duration': _duration(qos.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions)}


def default_output_name() -> str:
    """``rosbag2_YYYY_MM_DD-HH_MM_SS``, the name ``ros2 bag record`` picks."""
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


class RecorderNode(Node):
    """Records topics into a crash-safe rosbag2 bag (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.params = declare_params(self, PARAMS)
        add_param_validator(self, PARAMS, self._refuse_change)
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        if self.use_sim_time:
            self._detach_time_source()
        self.add_on_set_parameters_callback(self._refuse_sim_time_change)
        self._sim_ns = 0
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)   # timers run on wall time

        self.wanted = self._resolve_topics()
        output = self.params['output'] or default_output_name()
        self.output = os.path.abspath(output)
        if os.path.exists(self.output):
            raise InputError(f'output: {self.output}: already exists (choose another '
                             f'output or remove it)')
        compression = '' if self.params['compression'] == 'none' else self.params['compression']
        flush = self.params['flush_interval']
        try:
            self.writer = BagWriter(
                self.output, compression, self.params['chunk_size'], crash_safe=True,
                flush_interval_s=flush if flush > 0 else None,
                compression_level=self.params['compression_level'],
                custom_data={'recorder': self.get_fully_qualified_name(),
                             'log_time': 'sim' if self.use_sim_time else 'wall'})
        except OSError as exc:
            raise InputError(f'output: {self.output}: cannot create '
                             f'({exc.strerror or one_line(exc)})') from None

        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self.subscriptions_by_topic: dict = {}
        self._warned: set[str] = set()
        self._failed = ''
        self._clock_only = None            # /clock read for the time but not recorded
        self.diagnostics = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS.name, 10)
        self._scan()
        self._discovery = self.create_timer(self.params['discovery_interval'], self._scan,
                                            clock=self._wall)
        self._status_timer = self.create_timer(self.params['diagnostics_period'],
                                               self._publish_status, clock=self._wall)
        if flush > 0:
            self._flush_timer = self.create_timer(flush, self._flush, clock=self._wall)
        self.get_logger().info(
            f'recorder ready: {self.output} ({self.params["compression"]}, '
            f'{"sim" if self.use_sim_time else "wall"} time, '
            + ('all topics' if self.params['all_topics'] else
               f'{len(self.wanted)} topics: {", ".join(self.wanted)}') + ')')

    # --- parameters ------------------------------------------------------------------
    def _refuse_change(self, changes: dict) -> None:
        name = sorted(changes)[0]
        raise InputError(f'{self.get_name()}: {name}: read at start-up only '
                         f'(restart the recorder to change it)')

    def _refuse_sim_time_change(self, params) -> SetParametersResult:
        for param in params:
            if param.name == 'use_sim_time' and bool(param.value) != self.use_sim_time:
                return SetParametersResult(
                    successful=False, reason=f'{self.get_name()}: use_sim_time: read at '
                                             f'start-up only (restart the recorder)')
        return SetParametersResult(successful=True)

    def _detach_time_source(self) -> None:
        """Drop rclpy's own /clock subscription: the recorder reads /clock itself."""
        source = getattr(self, '_time_source', None)
        if source is not None:
            try:
                source.detach_node()
            except Exception as exc:  # noqa: BLE001 - keep it: only costs CPU
                self.get_logger().warning(f'could not detach the TimeSource: {one_line(exc)}')

    def _resolve_topics(self) -> list[str]:
        names = []
        for name in self.params['topics']:
            try:
                resolved = self.resolve_topic_name(name.strip())
            except Exception as exc:  # noqa: BLE001 - rclpy's InvalidTopicNameException
                raise InputError(f'{self.get_name()}: topics: {name!r}: invalid topic name '
                                 f'({one_line(exc)})') from None
            if resolved not in names:
                names.append(resolved)
        return names

    # --- time --------------------------------------------------------------------------
    def now_ns(self) -> int:
        """The log time (ns): sim time of the latest /clock, or wall time."""
        return self._sim_ns if self.use_sim_time else time.time_ns()

    # --- discovery ---------------------------------------------------------------------
    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _candidates(self) -> dict[str, list[str]]:
        graph = dict(self.get_topic_names_and_types())
        if self.params['all_topics']:
            return {name: types for name, types in graph.items()
                    if not any(part.startswith('_') for part in name.split('/'))}
        return {name: graph[name] for name in self.wanted if name in graph}

    def _scan(self) -> None:
        """Subscribe to every wanted topic that the graph now shows with a type."""
        clock = contract.CLOCK.name
        if self.use_sim_time and clock not in self.subscriptions_by_topic \
                and self._clock_only is None and not self._records(clock):
            self._clock_only = self.create_subscription(
                import_message(contract.CLOCK.type), clock, self._on_clock_only,
                QoSProfile(history=HistoryPolicy.KEEP_LAST,
                           depth=self.params['queue_depth'],
                           reliability=self._reliability(clock)), raw=True)
        for topic, types in self._candidates().items():
            if topic in self.subscriptions_by_topic or topic in self._warned or not types:
                continue
            if len(types) > 1:
                self._warn_once(f'{topic}#types', f'{topic}: several types '
                                f'({", ".join(types)}): recording {types[0]}')
            try:
                self._subscribe(topic, normalize_type(types[0]))
            except InputError as exc:
                self._warn_once(topic, f'{topic}: not recorded: {one_line(exc)}')

    def _records(self, topic: str) -> bool:
        return self.params['all_topics'] or topic in self.wanted

    def _reliability(self, topic: str) -> ReliabilityPolicy:
        infos = self.get_publishers_info_by_topic(topic)
        if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
            return ReliabilityPolicy.BEST_EFFORT
        return ReliabilityPolicy.RELIABLE

    def _subscribe(self, topic: str, msg_type: str) -> None:
        msg_class = import_message(msg_type)
        infos = self.get_publishers_info_by_topic(topic)
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                          for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.params['queue_depth'],
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
            else DurabilityPolicy.VOLATILE)
        offered = [offered_profile(i.qos_profile) for i in infos] or None
        self.writer.add_topic(topic, msg_type, qos_profiles=offered)
        self.counts[topic] = 0
        self.types[topic] = msg_type
        callback = self._make_callback(topic, msg_type)
        # No message-lost event callback: in the Jazzy wheels (Fast DDS 2.14) it deadlocks
        # the reader under real sample loss (take_event / on_sample_lost lock-order
        # inversion, ros2/rmw_fastrtps#890), which would freeze the recorder.
        sub = self.create_subscription(msg_class, topic, callback, qos, raw=True)
        self.subscriptions_by_topic[topic] = sub
        if topic == contract.CLOCK.name and self._clock_only is not None:
            self.destroy_subscription(self._clock_only)
            self._clock_only = None
        self.get_logger().info(
            f'recording {topic} ({msg_type}, {"best effort" if best_effort else "reliable"}'
            f'{", transient local" if latched else ""}, depth {self.params["queue_depth"]})')

    def _make_callback(self, topic: str, msg_type: str) -> Callable[[bytes], None]:
        """The hot path: bytes in, one ``write_raw``; no deserialization."""
        write = self.writer.write_raw
        counts = self.counts
        if topic == contract.CLOCK.name and self.use_sim_time \
                and msg_type == contract.CLOCK.type:
            def on_clock(data: bytes) -> None:
                try:
                    self._sim_ns = t = clock_ns(data)
                    write(topic, msg_type, data, t)
                except Exception as exc:  # noqa: BLE001
                    self._write_failed(exc)
                    return
                counts[topic] += 1
            return on_clock
        if self.use_sim_time:
            def on_message(data: bytes) -> None:
                try:
                    write(topic, msg_type, data, self._sim_ns)
                except Exception as exc:  # noqa: BLE001
                    self._write_failed(exc)
                    return
                counts[topic] += 1
            return on_message
        wall_ns = time.time_ns

        def on_message_wall(data: bytes) -> None:
            try:
                write(topic, msg_type, data, wall_ns())
            except Exception as exc:  # noqa: BLE001
                self._write_failed(exc)
                return
            counts[topic] += 1
        return on_message_wall

    def _on_clock_only(self, data: bytes) -> None:
        try:
            self._sim_ns = clock_ns(data)
        except (struct.error, IndexError):
            pass

    def _write_failed(self, exc: BaseException) -> None:
        """A write error (disk full, ...): stop recording with exit code 1."""
        if not self._failed:
            self._failed = f'{self.output}: write failed: {one_line(exc)}'
            self.get_logger().error(self._failed)
            request_shutdown(self, 1, self._failed)

    def _flush(self) -> None:
        """Close the open chunk (then safe on disk) even when no message comes."""
        try:
            self.writer.flush()
        except Exception as exc:  # noqa: BLE001
            self._write_failed(exc)

    # --- status ------------------------------------------------------------------------
    def status(self) -> DiagnosticStatus:
        """Counts per topic, flushed messages, chunks, missing topics."""
        missing = [t for t in self.wanted if t not in self.subscriptions_by_topic] \
            if not self.params['all_topics'] else []
        level = DiagnosticStatus.ERROR if self._failed else DiagnosticStatus.OK
        total = sum(self.counts.values())
        message = self._failed or f'{total} messages on {len(self.counts)} topics'
        values = [KeyValue(key='output', value=self.output),
                  KeyValue(key='log_time', value='sim' if self.use_sim_time else 'wall'),
                  KeyValue(key='messages', value=str(total)),
                  KeyValue(key='flushed', value=str(self.writer.flushed_count)),
                  KeyValue(key='chunks', value=str(self.writer.chunk_count)),
                  KeyValue(key='waiting_for', value=', '.join(missing))]
        values += [KeyValue(key=f'count {topic}', value=str(n))
                   for topic, n in self.counts.items()]
        return DiagnosticStatus(level=level, name=self.get_fully_qualified_name(),
                                message=message, hardware_id=self.output, values=values)

    def _publish_status(self) -> None:
        msg = DiagnosticArray()
        stamp = self.now_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.status = [self.status()]
        self.diagnostics.publish(msg)

    # --- shutdown ----------------------------------------------------------------------
    def drain(self, quiet_s: float = 0.02, limit_s: float = 0.5) -> int:
        """Take what is still queued in the subscriptions (after the executor stopped)."""
        taken = 0
        deadline = time.monotonic() + limit_s
        callbacks = {topic: sub.callback for topic, sub in self.subscriptions_by_topic.items()}
        idle_since = None
        while time.monotonic() < deadline:
            got = 0
            for topic, sub in self.subscriptions_by_topic.items():
                while True:
                    try:
                        with sub.handle:
                            taken_msg = sub.handle.take_message(sub.msg_type, sub.raw)
                    except Exception:  # noqa: BLE001 - handle already gone
                        break
                    if taken_msg is None:
                        break
                    callbacks[topic](taken_msg[0])
                    got += 1
            taken += got
            if got:
                idle_since = None
            elif idle_since is None:
                idle_since = time.monotonic()
            elif time.monotonic() - idle_since >= quiet_s:
                break
            time.sleep(0.002)
        return taken

    def on_shutdown(self) -> None:
        if not self._failed:
            drained = self.drain()
            if drained:
                self.get_logger().info(f'took {drained} queued messages after the stop')
        try:
            self._publish_status()
        except Exception:  # noqa: BLE001 - context going down
            pass
        try:
            self.writer.close()
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f'{self.output}: could not finalize: {one_line(exc)}')
            raise
        counts = ', '.join(f'{topic} {n}' for topic, n in self.counts.items()) or 'none'
        self.get_logger().info(f'recorded {sum(self.counts.values())} messages into '
                               f'{self.output}: {counts}')




def main(args=None) -> int:
    profile = None
    # the deep-buffer profile for its own participant (unless the user has one): a
    # recorder stalled for a moment must not make the transport drop samples
    if own_profile_wanted():
        fd, profile = tempfile.mkstemp(prefix='pfc_recorder_fastdds_', suffix='.xml')
        os.close(fd)
        write_fastdds_profile(profile)
        os.environ[FASTDDS_PROFILE_ENV] = profile    # read when rclpy.init creates the participant
    try:
        return run_node(RecorderNode, args)
    finally:
        if profile is not None:
            try:
                os.remove(profile)
            except OSError:
                pass


if __name__ == '__main__':
    raise SystemExit(main())
