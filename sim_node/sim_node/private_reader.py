"""A reader of rclpy's own making (its handle, QoS and lifetime) that the executor does not
see: messages are taken from it when the caller asks, through rcl with ctypes
(rcl_take_serialized_message), with what rclpy's callbacks do not hand on: the sending
publisher's GID (for Fast DDS its DDS GUID, the same 16 bytes the graph reports as
TopicEndpointInfo.endpoint_gid). The middleware fills it at arrival, whatever the
executor is doing, so it also tells what has come that the executor has not reached yet.
"""

from __future__ import annotations

import ctypes

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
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


class PrivateReader:
    """Subscribe `node` to `topic` outside the executor; take() the next message. Call
    destroy() before the node goes."""

    def __init__(self, node, msg_type, topic: str, qos):
        _, rcutils = _rcl()
        check_is_valid_msg_type(msg_type)
        with node.handle:
            self._handle = _rclpy.Subscription(node.handle, msg_type, node.resolve_topic_name(topic), qos.get_c_qos_profile())
        self._node = node
        self._buffer = _Bytes()
        allocator = rcutils.rcutils_get_default_allocator()
        if rcutils.rcutils_uint8_array_init(ctypes.byref(self._buffer), 256, ctypes.byref(allocator)):
            raise MemoryError(f"cannot allocate a receive buffer for {topic}")
        self._info = _MessageInfo()

    def take(self) -> tuple[bytes, bytes] | None:
        """(serialized message, sender GID) of the next message, or None."""
        if self._handle is None:
            return None
        rcl, _ = _rcl()
        ctypes.memset(ctypes.byref(self._info), 0, ctypes.sizeof(self._info))
        with self._handle:
            ret = rcl.rcl_take_serialized_message(self._handle.pointer, ctypes.byref(self._buffer), ctypes.byref(self._info), None)
        if ret == _TAKE_FAILED:
            return None
        if ret != 0:
            self._node.get_logger().error(f"rcl_take_serialized_message returned {ret}")
            return None
        return ctypes.string_at(self._buffer.buffer, self._buffer.buffer_length), bytes(self._info.publisher_gid.data)

    def destroy(self) -> None:
        if self._handle is None:
            return
        _, rcutils = _rcl()
        self._handle.destroy_when_not_in_use()
        self._handle = None
        rcutils.rcutils_uint8_array_fini(ctypes.byref(self._buffer))
