"""Receiving large messages with one socket read each (rospy subscribers).

rospy's TCPROS subscriber reads a message in pieces: every ``recv(buff_size)`` returns what
the loopback has ready (tens to hundreds of kB), allocates a fresh ``buff_size`` bytes
object, copies it into a ``BytesIO``, and takes the interpreter lock back before the next
piece; the complete message is then copied out of the ``BytesIO`` once more. For a 3 MB
taps message or a 4.9 MB cloud that is dozens of lock hand-overs, each of which can wait a
whole switch interval behind a busy worker thread, and three copies into freshly faulted
memory (``bench/bench_transport.py`` measures it).

:func:`install` replaces the subscriber protocol's ``read_messages`` (rospy's documented
hook: "protocol can optionally read more data from the socket") with one that, once the
4-byte length of a large message is in, reads the rest of it straight into one buffer with
a single ``recv_into(..., MSG_WAITALL)``: the kernel fills it while the interpreter lock is
free for the other threads, and rospy's loop sees an empty buffer again. Messages smaller
than :data:`MIN_BYTES`, or already complete in rospy's buffer, go through rospy's own code.
The callbacks get messages of the same types with the same bytes (``uint8[]`` fields as
``bytes``; an ``AnyMsg`` keeps the received buffer, a ``bytearray``, as its serialized
form), and ``queue_size`` works as before (``tests/ros/test_socket_patch.py``).

One difference shows outside the messages: rospy's per-connection byte count (the bus
statistics ``rosnode info`` reports) only sees the bytes its own reads took, a few kB of each
large message.

It is process-wide (every subscriber of the process), applied by the nodes that receive
frame-sized topics (processing_node, cloud_node; parameter ``fast_receive``), and can be
undone with :func:`uninstall`.
"""
from __future__ import annotations

import socket
import struct
import threading

from genpy import DeserializationError as _DeserializationError
from rospy import AnyMsg as _AnyMsg
from rospy.impl.tcpros_base import TCPROSTransportProtocol
from rospy.impl.tcpros_base import TransportTerminated as _TransportTerminated
from rospy.impl.tcpros_pubsub import TCPROSSub

#: below this many bytes a message is read the rospy way
MIN_BYTES = 1 << 16

_lock = threading.Lock()
_original = None


def _fast_read_messages(self, b, msg_queue, sock):
    btell = b.tell()
    if sock is None or btell < 4:
        return _original(self, b, msg_queue, sock)
    view = b.getbuffer()
    try:
        (size,) = struct.unpack_from("<I", view, 0)
        have = btell - 4
        if size < MIN_BYTES or have >= size:
            view.release()
            return _original(self, b, msg_queue, sock)
        buf = bytearray(size)
        buf[:have] = view[4:btell]
    finally:
        view.release()
    b.seek(0)
    b.truncate(0)
    mv = memoryview(buf)
    try:
        while have < size:
            n = sock.recv_into(mv[have:], size - have, socket.MSG_WAITALL)
            if n == 0:
                raise _TransportTerminated("unable to receive data from sender, "
                                           "check sender's logs for details")
            have += n
    except OSError as e:
        raise _TransportTerminated(f"receiving a {size}-byte message: {e}") from e
    finally:
        mv.release()
    cls = self.recv_data_class
    # a typed message is deserialized from bytes, as rospy does (its uint8[] fields become
    # bytes); an AnyMsg keeps the buffer itself as its serialized form: no copy
    data = buf if cls is _AnyMsg else bytes(buf)
    try:
        msg_queue.append(cls().deserialize(data))
    except Exception as e:
        raise _DeserializationError(f"cannot deserialize: {e}") from e
    if self.queue_size is not None:
        del msg_queue[:-self.queue_size]


def install() -> bool:
    """Use :func:`_fast_read_messages` for every rospy subscriber of this process.

    Returns False (and changes nothing) when rospy's subscriber protocol is not the one this
    was written against, i.e. it already reads from the socket itself."""
    global _original
    with _lock:
        if _original is not None:
            return True
        if TCPROSSub.read_messages is not TCPROSTransportProtocol.read_messages:
            return False
        _original = TCPROSSub.read_messages
        TCPROSSub.read_messages = _fast_read_messages
        return True


def uninstall() -> None:
    global _original
    with _lock:
        if _original is not None:
            if TCPROSSub.__dict__.get("read_messages") is _fast_read_messages:
                del TCPROSSub.read_messages
            _original = None


def installed() -> bool:
    return _original is not None
