"""Take a message together with its publisher's GID (node-side: loads rcl through ctypes).

rclpy 7.1.5 (Jazzy, PyPI wheels) returns a ``MessageInfo`` dict from ``Subscription.take_message``
with the timestamps and sequence numbers only: the ``publisher_gid`` of ``rmw_message_info_t`` is not
copied into it. :class:`GidTaker` calls ``rcl_take_serialized_message`` on the subscription's own
``rcl_subscription_t`` (``Subscription.handle.pointer``) and reads the whole ``rmw_message_info_t``,
so each message comes with the 16-byte GID of the writer that sent it. That GID is the
``endpoint_gid`` the graph reports for the publisher (``Node.get_publishers_info_by_topic``), which
names its node: ``ffsm_interfaces.admission.PublisherGate`` decides from there.

The struct layouts are those of the rmw / rcutils headers shipped with the wheels (.venv/include:
``RMW_GID_STORAGE_SIZE`` 16, Jazzy). tests/test_hostile_graph.py exercises the whole path (a GID
that did not match the graph's would refuse the graph's own messages and stall the run).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
from typing import Any

__all__ = ['GidTaker', 'gid_hex', 'load_rcl']

RMW_GID_STORAGE_SIZE = 16
RMW_RET_OK = 0
RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


class _Uint8Array(ctypes.Structure):           # rcutils_uint8_array_t == rcl_serialized_message_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):                  # rmw_gid_t
    _fields_ = [('implementation_identifier', ctypes.c_char_p),
                ('data', ctypes.c_uint8 * RMW_GID_STORAGE_SIZE)]


class _MessageInfo(ctypes.Structure):          # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


_LIBS: tuple[Any, Any] | None = None


def _find(name: str) -> str:
    """The path of ``lib<name>.so`` as loaded by this process (rclpy loaded it), else a lookup."""
    try:
        with open('/proc/self/maps') as fh:
            for line in fh:
                path = line.rsplit(' ', 1)[-1].strip()
                if os.path.basename(path) == f'lib{name}.so':
                    return path
    except OSError:
        pass
    return ctypes.util.find_library(name) or f'lib{name}.so'


def load_rcl() -> tuple[Any, Any]:
    """``(librcl, librcutils)`` with the prototypes used here (rclpy must be imported first)."""
    global _LIBS
    if _LIBS is None:
        import rclpy._rclpy_pybind11  # noqa: F401 - loads librcl / librcutils into the process
        rcl = ctypes.CDLL(_find('rcl'))
        rcu = ctypes.CDLL(_find('rcutils'))
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                                    ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
        rcu.rcutils_get_default_allocator.restype = _Allocator
        rcu.rcutils_uint8_array_init.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
        rcu.rcutils_uint8_array_init.restype = ctypes.c_int
        rcu.rcutils_uint8_array_fini.argtypes = [ctypes.c_void_p]
        rcu.rcutils_uint8_array_fini.restype = ctypes.c_int
        rcu.rcutils_reset_error.argtypes = []
        rcu.rcutils_reset_error.restype = None
        _LIBS = (rcl, rcu)
    return _LIBS


def gid_hex(gid: bytes | Any) -> str:
    return bytes(gid).hex()


class GidTaker:
    """Takes serialized messages from one rclpy ``Subscription`` with the publisher's GID.

    ``take()`` returns ``(cdr_bytes, gid_bytes)`` or None when nothing is pending; the caller
    deserializes (``rclpy.serialization.deserialize_message``) if it wants the message object.
    One buffer per taker, grown by rcl as needed and freed by :meth:`close`.
    """

    def __init__(self, subscription: Any, capacity: int = 4096) -> None:
        self._rcl, self._rcu = load_rcl()
        self.subscription = subscription
        self._handle = subscription.handle
        self._array = _Uint8Array()
        self._info = _MessageInfo()
        alloc = self._rcu.rcutils_get_default_allocator()
        if self._rcu.rcutils_uint8_array_init(ctypes.byref(self._array), capacity, ctypes.byref(alloc)) != 0:
            raise MemoryError('rcutils_uint8_array_init failed')
        self._open = True

    def take(self) -> tuple[bytes, bytes] | None:
        with self._handle:
            ptr = self._handle.pointer
            ret = self._rcl.rcl_take_serialized_message(ptr, ctypes.byref(self._array), ctypes.byref(self._info),
                                                        None)
        if ret != RMW_RET_OK:
            self._rcu.rcutils_reset_error()
            if ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED:
                return None
            raise RuntimeError(f'rcl_take_serialized_message failed ({ret}) on {self.subscription.topic_name}')
        data = ctypes.string_at(self._array.buffer, self._array.buffer_length)
        return data, bytes(self._info.publisher_gid.data)

    def close(self) -> None:
        if self._open:
            self._open = False
            self._rcu.rcutils_uint8_array_fini(ctypes.byref(self._array))

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:   # noqa: BLE001 - interpreter shutdown
            pass
