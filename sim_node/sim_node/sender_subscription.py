"""A subscription that tells who sent each message: the DDS publisher GID.

rclpy hands a callback the message and at most its timestamps and sequence numbers;
rmw_message_info_t also carries the sending publisher's GID (for Fast DDS its DDS
GUID, the same 16 bytes the graph reports as TopicEndpointInfo.endpoint_gid), which is
what lets the simulator take a robot's commands only from the publisher it matched
(docs/faults.md). So the messages are read from a reader of rclpy's own making (its
handle, QoS and lifetime) kept out of the executor, through rcl with ctypes
(rcl_take_serialized_message, then rclpy's deserializer). A plain raw subscription on
the same topic is the doorbell: its callback, in the executor, takes whatever the
reader holds. The middleware fills the two readers one after the other, so a doorbell
can ring before the reader has its copy: the subscription counts the rings it owes a
message and a timer takes until it has them. (One retry 2 ms later was not enough on a
loaded machine: a lockstep command then waited in the reader for the next tick's
doorbell, after the deadline. A guard condition rung by rcl's on-new-message callback
would be neater, but rclpy's events executor does not run guard conditions.)
"""

from __future__ import annotations

import ctypes
import time

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.serialization import deserialize_message
from rclpy.type_support import check_is_valid_msg_type

_GID_SIZE = 16  # RMW_GID_STORAGE_SIZE in Jazzy's rmw/types.h
_TAKE_FAILED = 401  # RCL_RET_SUBSCRIPTION_TAKE_FAILED: nothing (more) to take


class _Gid(ctypes.Structure):
    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * _GID_SIZE)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [
        ("source_timestamp", ctypes.c_int64),
        ("received_timestamp", ctypes.c_int64),
        ("publication_sequence_number", ctypes.c_uint64),
        ("reception_sequence_number", ctypes.c_uint64),
        ("publisher_gid", _Gid),
        ("from_intra_process", ctypes.c_bool),
    ]


class _Allocator(ctypes.Structure):  # rcutils_allocator_t
    _fields_ = [(name, ctypes.c_void_p) for name in ("allocate", "deallocate", "reallocate", "zero_allocate", "state")]


class _Bytes(ctypes.Structure):  # rcutils_uint8_array_t (= rcl_serialized_message_t)
    _fields_ = [
        ("buffer", ctypes.POINTER(ctypes.c_uint8)),
        ("buffer_length", ctypes.c_size_t),
        ("buffer_capacity", ctypes.c_size_t),
        ("allocator", _Allocator),
    ]


_lib = None


def _rcl():
    """librcl and librcutils as rclpy loaded them (same soname: the same copies)."""
    global _lib
    if _lib is None:
        rcl, rcutils = ctypes.CDLL("librcl.so"), ctypes.CDLL("librcutils.so")
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Bytes), ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_Bytes), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_init.restype = ctypes.c_int
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Bytes)]
        rcutils.rcutils_uint8_array_fini.restype = ctypes.c_int
        _lib = rcl, rcutils
    return _lib


class SenderSubscription:
    """Subscribe `node` to `topic`; callback(msg, gid) with the sender's 16-byte GID.
    Call destroy() before the node goes."""

    RETRY_S = 0.002  # the timer's period while a ring is owed its message
    GIVE_UP_S = 1.0  # a message the doorbell's reader had and this one not (its history overflowed)

    def __init__(self, node, msg_type, topic: str, qos, callback):
        _, rcutils = _rcl()
        check_is_valid_msg_type(msg_type)
        with node.handle:
            self._handle = _rclpy.Subscription(node.handle, msg_type, node.resolve_topic_name(topic), qos.get_c_qos_profile())
        self._node, self._type, self._callback = node, msg_type, callback
        self._buffer = _Bytes()
        allocator = rcutils.rcutils_get_default_allocator()
        if rcutils.rcutils_uint8_array_init(ctypes.byref(self._buffer), 256, ctypes.byref(allocator)):
            raise MemoryError(f"cannot allocate a receive buffer for {topic}")
        self._info = _MessageInfo()
        # Rings minus messages taken: above 0 the reader is behind the doorbell, below 0
        # ahead (a take got messages whose rings are still to come); since when.
        self._owed, self._since = 0, 0.0
        self._retry = node.create_timer(self.RETRY_S, self._on_retry, autostart=False)
        self._doorbell = node.create_subscription(msg_type, topic, self._on_doorbell, qos, raw=True)

    def _on_doorbell(self, _raw) -> None:
        now = time.monotonic()
        if self._owed < 0 and now - self._since > self.GIVE_UP_S:
            self._owed = 0  # rings that never came: the doorbell's reader's history overflowed
        self._owed += 1
        self._take_all(now)
        if self._owed == 1:  # behind from now on: the timer takes what is owed
            self._since = now
            self._retry.reset()

    def _on_retry(self) -> None:
        now = time.monotonic()
        self._take_all(now)
        if self._owed <= 0 or now - self._since > self.GIVE_UP_S:
            self._retry.cancel()
            if self._owed > 0:  # messages this reader never had (its history overflowed)
                self._owed = 0

    def _take_all(self, now: float) -> None:
        """Hand every message the reader holds to the callback."""
        rcl, _ = _rcl()
        was = self._owed
        while self._handle is not None:
            ctypes.memset(ctypes.byref(self._info), 0, ctypes.sizeof(self._info))
            with self._handle:
                ret = rcl.rcl_take_serialized_message(self._handle.pointer, ctypes.byref(self._buffer), ctypes.byref(self._info), None)
            if ret == _TAKE_FAILED:
                break
            if ret != 0:
                self._node.get_logger().error(f"rcl_take_serialized_message returned {ret}")
                break
            self._owed -= 1
            data = ctypes.string_at(self._buffer.buffer, self._buffer.buffer_length)
            self._callback(deserialize_message(data, self._type), bytes(self._info.publisher_gid.data))
        if self._owed < 0 <= was:
            self._since = now  # ahead from now on

    def destroy(self) -> None:
        if self._handle is None:
            return
        _, rcutils = _rcl()
        self._node.destroy_subscription(self._doorbell)
        self._node.destroy_timer(self._retry)
        self._handle.destroy_when_not_in_use()
        self._handle = None
        rcutils.rcutils_uint8_array_fini(ctypes.byref(self._buffer))
