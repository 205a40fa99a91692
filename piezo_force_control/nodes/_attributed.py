"""A subscription that knows who sent each message: the publisher's GID with the bytes.

rclpy 7.1.6 (Jazzy) hands a callback the message info without the publisher's GID (its
binding keeps only the timestamps and sequence numbers of ``rmw_message_info_t``). The
cantilever must tell its one driver from any other publisher on ``cantilever/voltage``,
so :class:`AttributedSubscription` takes its messages itself, through rcl's
``rcl_take_serialized_message`` (ctypes), with the whole ``rmw_message_info_t``.

It is an rclpy :class:`~rclpy.waitable.Waitable` holding one rcl subscription, so both
executors wake it without Python in the middleware's threads: the EventsExecutor sets
rmw's new-message callback on the subscription in C++ (a Python callback from a DDS
thread would need the GIL, which a publisher holds while it delivers to a reader of the
same process: a deadlock, measured), the SingleThreadedExecutor puts it in its wait set.
The user callback runs in :meth:`take_data`, in the executor's thread, once per message:
``callback(data, gid, source_timestamp_ns)``. The GID is the ``endpoint_gid`` that
``get_publishers_info_by_topic`` shows (16 bytes in Jazzy).

:func:`attribution_available` says whether this works here (librcl found, the struct
layout of this rmw); without it the caller falls back to a plain subscription.
"""
from __future__ import annotations

import ctypes
import ctypes.util
from typing import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.waitable import NumberOfEntities, Waitable

from ..fastdds import gid_pid

__all__ = ['AttributedSubscription', 'attribution_available', 'gid_text', 'gid_pid',
           'GID_SIZE']

#: bytes of an rmw GID (RMW_GID_STORAGE_SIZE, Jazzy)
GID_SIZE = 16


class _Gid(ctypes.Structure):
    _fields_ = [('implementation_identifier', ctypes.c_char_p),
                ('data', ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):
    """``rmw_message_info_t`` (rmw 7, Jazzy)."""
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


class _Allocator(ctypes.Structure):
    _fields_ = [(name, ctypes.c_void_p) for name in
                ('allocate', 'deallocate', 'reallocate', 'zero_allocate', 'state')]


class _Uint8Array(ctypes.Structure):
    """``rcutils_uint8_array_t`` = ``rmw_serialized_message_t``."""
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


_LIBS: tuple | None = None
_LIBS_ERROR = ''


def _load(name: str):
    """The shared library ``lib<name>.so`` this process has loaded (rclpy's extension
    links it), else the one the loader finds."""
    try:
        return ctypes.CDLL(f'lib{name}.so')
    except OSError:
        with open('/proc/self/maps', encoding='utf-8', errors='replace') as maps:
            for line in maps:
                path = line.split()[-1]
                if path.endswith(f'/lib{name}.so'):
                    return ctypes.CDLL(path)
        found = ctypes.util.find_library(name)
        if found:
            return ctypes.CDLL(found)
        raise


def _libs():
    """(librcl, librcutils) with the signatures used here, or None (see _LIBS_ERROR)."""
    global _LIBS, _LIBS_ERROR
    if _LIBS is None and not _LIBS_ERROR:
        try:
            rcl, rcutils = _load('rcl'), _load('rcutils')
            rcutils.rcutils_get_default_allocator.restype = _Allocator
            rcutils.rcutils_uint8_array_init.argtypes = [
                ctypes.POINTER(_Uint8Array), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
            rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Uint8Array)]
            rcl.rcl_take_serialized_message.argtypes = [
                ctypes.c_void_p, ctypes.POINTER(_Uint8Array), ctypes.POINTER(_MessageInfo),
                ctypes.c_void_p]
            _LIBS = (rcl, rcutils)
        except (OSError, AttributeError) as exc:
            _LIBS_ERROR = f'librcl/librcutils not usable through ctypes: {exc}'
    return _LIBS


def attribution_available() -> str:
    """'' if publisher GIDs can be read here, else why not."""
    _libs()
    return _LIBS_ERROR


def gid_text(gid: bytes) -> str:
    """A GID as ``ros2 topic info --verbose`` prints it (``01.0f.78.…``)."""
    return '.'.join(format(x, '02x') for x in bytes(gid))


class _Done:
    """Already finished: ``await`` gives None at once, and so does a call."""

    __slots__ = ()

    def __await__(self):
        return iter(())

    def __call__(self) -> None:
        return None


_DONE = _Done()


class AttributedSubscription(Waitable):
    """``callback(data, gid, source_timestamp_ns)`` for every message on ``topic``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node it belongs to (added as one of its waitables).
    msg_type : message class
        The topic's type (the bytes handed over are its CDR serialization).
    topic : str
        Resolved or relative name (resolved as rclpy resolves a subscription's).
    qos : rclpy.qos.QoSProfile
    callback : callable
        ``(data: bytes, gid: bytes, source_timestamp_ns: int)``, in the executor thread.
    """

    def __init__(self, node, msg_type, topic: str, qos, callback: Callable):
        libs = _libs()
        if libs is None:
            raise RuntimeError(_LIBS_ERROR)
        self._rcl, self._rcutils = libs
        super().__init__(node.default_callback_group)
        self.callback = callback
        self.msg_type = msg_type
        from rclpy.type_support import check_is_valid_msg_type
        check_is_valid_msg_type(msg_type)    # loads its type support (as rclpy does)
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos.get_c_qos_profile())
        self.topic_name = self.handle.get_topic_name()
        self._buffer = _Uint8Array()
        allocator = self._rcutils.rcutils_get_default_allocator()
        if self._rcutils.rcutils_uint8_array_init(ctypes.byref(self._buffer), 256,
                                                  ctypes.byref(allocator)) != 0:
            raise MemoryError('rcutils_uint8_array_init failed')
        self._info = _MessageInfo()
        # the take's arguments, made once: ctypes.byref and the GID's address per
        # message cost as much as the take itself
        self._take_args = (None, ctypes.byref(self._buffer), ctypes.byref(self._info), None)
        self._gid_address = ctypes.addressof(self._info.publisher_gid.data)
        self._index = None
        self._node = node
        self.taken = 0
        node.add_waitable(self)

    def get_publisher_count(self) -> int:
        return self.handle.get_publisher_count()

    # --- Waitable ---------------------------------------------------------------------
    def __enter__(self):
        self.handle.__enter__()

    def __exit__(self, t, v, tb):
        self.handle.__exit__(t, v, tb)

    def get_num_entities(self) -> NumberOfEntities:
        return NumberOfEntities(num_subs=1)

    def add_to_wait_set(self, wait_set) -> None:
        self._index = wait_set.add_subscription(self.handle)

    def is_ready(self, wait_set) -> bool:
        return self._index is not None and wait_set.is_ready('subscription', self._index)

    def take_data(self):
        """Take every queued message and hand each to the callback (here, not in
        :meth:`execute`: no task per message on the lockstep's path)."""
        handle = self.handle
        if handle is None:
            return None
        take = self._rcl.rcl_take_serialized_message
        buffer, info, callback = self._buffer, self._info, self.callback
        string_at, gid_address = ctypes.string_at, self._gid_address
        with handle:
            args = (handle.pointer,) + self._take_args[1:]
            while take(*args) == 0:
                self.taken += 1
                callback(string_at(buffer.buffer, buffer.buffer_length),
                         string_at(gid_address, GID_SIZE), info.source_timestamp)
        return None

    def execute(self, taken_data) -> '_Done':
        """Nothing left to do (:meth:`take_data` ran the callback): a done awaitable that
        is also a callable, so neither executor builds a coroutine per message (the
        EventsExecutor wraps what this returns in a Task and calls it; the
        SingleThreadedExecutor awaits it)."""
        return _DONE

    def destroy(self) -> None:
        """Leave the node's waitables, then free the subscription and the buffer."""
        if self.handle is None:
            return
        self._node.remove_waitable(self)
        self.handle.destroy_when_not_in_use()
        self.handle = None
        self._rcutils.rcutils_uint8_array_fini(ctypes.byref(self._buffer))
