"""Opening a python-can bus the way python-can's own tools do.

Defaults come from python-can's configuration (``can.rc``, ``CAN_INTERFACE`` /
``CAN_CHANNEL`` / ``CAN_CONFIG``, ``~/.canrc``...), so a user who set python-can up once
needs no flags; with nothing configured at all the bus is python-can's in-process
``virtual`` bus.
"""

from __future__ import annotations

import os
from typing import Any

import can


def bus_config(interface: str | None = None, channel: Any = None, **kwargs: Any) -> dict:
    """The python-can bus configuration for these arguments (None = take the configured
    default); ``interface`` falls back to ``"virtual"`` when nothing is configured."""
    given = {k: v for k, v in dict(kwargs, interface=interface, channel=channel).items()
             if v is not None}
    try:
        config = dict(can.util.load_config(config=given))
    except can.CanInterfaceNotImplementedError:
        if interface is not None:
            known = ", ".join(sorted(can.VALID_INTERFACES))
            raise ValueError(f"CAN interface {interface!r} is not one of: {known}") from None
        config = dict(can.util.load_config(config=dict(given, interface="virtual")))
    if config.get("interface") == "virtual" and config.get("channel") is None:
        config["channel"] = "vinjector"
    return config


def open_bus(interface: str | None = None, channel: Any = None, **kwargs: Any) -> can.BusABC:
    """A python-can bus for ``bus_config(interface, channel, **kwargs)``; errors name the
    interface and channel."""
    config = bus_config(interface, channel, **kwargs)
    try:
        return can.Bus(**config)
    except (can.CanError, OSError, ImportError) as exc:
        raise OSError(f"cannot open CAN interface {config.get('interface')!r} channel "
                      f"{config.get('channel')!r}: {exc}") from exc


def supports_kernel_filters(bus: can.BusABC) -> bool:
    """Whether ``bus.set_filters`` filters in the kernel/hardware (socketcan and others
    that implement ``_apply_filters``) rather than in Python after reception."""
    return type(bus)._apply_filters is not can.BusABC._apply_filters


# ---- the device's frame I/O ----------------------------------------------------------
#
# The device reads frames as tuples (arbitration_id, data, flags, timestamp, message):
# no can.Message is built where the interface lets us read its socket ourselves (the
# message, for the log, is made only when asked for). ``FrameIO.open(bus)`` picks the
# reader: udp_multicast and socketcan are read straight from their socket in batches,
# with the kernel's count of dropped datagrams/frames (SO_RXQ_OVFL); any other interface
# through python-can's ``recv``.

import errno as _errno
import logging as _logging
import select as _select
import socket as _socket
import struct as _struct
import time as _time

_log = _logging.getLogger("vinjector.device")

EXTENDED, REMOTE, ERROR, FD = 1, 2, 4, 8
SO_TIMESTAMPNS = getattr(_socket, "SO_TIMESTAMPNS", 35)
SO_RXQ_OVFL = getattr(_socket, "SO_RXQ_OVFL", 40)
_TIMESPEC = _struct.Struct("@ll")
_U32 = _struct.Struct("=I")
_DOUBLE = _struct.Struct(">d")
# Consecutive failing reads (no frame in between) after which the reader pauses 10 ms: a
# bus that fails every read (an interface gone down) must not spin a CPU. A bad datagram
# between good ones never pauses.
BROKEN_AFTER = 50


def _drop_from_port(sock: _socket.socket, port: int) -> bool:
    """Attach a classic BPF socket filter to the UDP socket ``sock`` that drops datagrams
    whose UDP source port is ``port`` (a UDP socket's filter sees the packet from its UDP
    header on). False where it cannot be attached."""
    import ctypes

    code = [(0x28, 0, 0, 0),            # ldh [0]: the UDP source port
            (0x15, 0, 1, port),         # jeq #port ? next : accept
            (0x06, 0, 0, 0),            # ret #0: drop
            (0x06, 0, 0, 0xFFFFFFFF)]   # ret #-1: keep the whole datagram
    program = b"".join(_struct.pack("=HBBI", *insn) for insn in code)
    buf = ctypes.create_string_buffer(program)
    fprog = _struct.pack("@HP", len(code), ctypes.addressof(buf))
    try:
        sock.setsockopt(_socket.SOL_SOCKET, getattr(_socket, "SO_ATTACH_FILTER", 26), fprog)
    except OSError:
        return False
    return True
_pause = _time.sleep


def _grow_receive_buffer(sock: _socket.socket, size: int = 4 << 20) -> None:
    """Ask for a receive buffer of ``size`` bytes (the kernel caps it at
    net.core.rmem_max): frames that arrive while the device simulates wait there."""
    try:
        if sock.getsockopt(_socket.SOL_SOCKET, _socket.SO_RCVBUF) < size:
            sock.setsockopt(_socket.SOL_SOCKET, _socket.SO_RCVBUF, size)
    except OSError:
        pass


def frame_flags(msg: can.Message) -> int:
    return ((EXTENDED if msg.is_extended_id else 0) | (REMOTE if msg.is_remote_frame else 0)
            | (ERROR if msg.is_error_frame else 0) | (FD if msg.is_fd else 0))


def frame_of(msg: can.Message) -> tuple:
    return (msg.arbitration_id, bytes(msg.data), frame_flags(msg), msg.timestamp, msg)


def message_of(frame: tuple, channel: Any = None) -> can.Message:
    """The can.Message of a frame tuple (made now, on ``channel``, if the reader did not
    make one)."""
    msg = frame[4]
    if msg is not None:
        return msg
    fid, data, flags, ts, _ = frame
    return can.Message(timestamp=ts, arbitration_id=fid, data=data,
                       is_extended_id=bool(flags & EXTENDED),
                       is_remote_frame=bool(flags & REMOTE),
                       is_error_frame=bool(flags & ERROR), is_fd=bool(flags & FD),
                       dlc=len(data), channel=channel, check=False)


class FrameIO:
    """python-can's own ``recv``/``send``, for any interface.

    Counters (read by the device): ``dropped`` frames the interface reports it dropped
    (since open), ``rx_errors`` failed reads or undecodable frames with ``rx_error_kinds``
    by kind and ``last_rx_error`` (text).
    """

    kind = "python-can"

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.dropped = 0
        self.rx_errors = 0
        self.rx_error_kinds: dict[str, int] = {}
        self.last_rx_error = ""
        self._failing = 0
        # Does the interface hand us back our own frames? (udp_multicast always does)
        self.echoes = bool(getattr(bus, "receive_own_messages", False))

    @staticmethod
    def open(bus: can.BusABC) -> "FrameIO":
        own = getattr(bus, "frame_io", None)    # a bus that brings its own (virtual time)
        if own is not None:
            return own()
        for cls in (UdpMulticastIO, SocketcanIO, VirtualIO):
            if cls.handles(bus):
                try:
                    return cls(bus)
                except (OSError, AttributeError, ImportError) as exc:
                    _log.info("%s reader unavailable (%s); using python-can's recv",
                              cls.kind, exc)
        return FrameIO(bus)

    def _error(self, kind: str, text: str, read_failed: bool = True) -> None:
        """Count a receive error; ``read_failed``: the read itself failed (not merely its
        content), which after ``BROKEN_AFTER`` in a row pauses 10 ms."""
        self.rx_errors += 1
        self.rx_error_kinds[kind] = self.rx_error_kinds.get(kind, 0) + 1
        self.last_rx_error = text
        if read_failed:
            self._failing += 1
            if self._failing >= BROKEN_AFTER:
                self._failing = 0
                _pause(0.01)

    def close(self) -> None:
        """Release what the reader opened itself (not the bus)."""

    def poll_drops(self) -> None:
        """Refresh ``dropped`` where the interface can only be asked (see subclasses)."""

    def recv_batch(self, timeout: float, limit: int, out: list) -> None:
        """Append to ``out`` the frames waiting (at most ``limit``), waiting up to
        ``timeout`` s for the first. Never raises for a bad frame or a failed read: it
        counts it."""
        bus = self.bus
        wait = timeout
        for _ in range(limit):
            try:
                msg = bus.recv(timeout=wait)
            except Exception as exc:  # noqa: BLE001 - counted; the device serves on
                self._error(type(exc).__name__, f"{exc}" + (
                    f" ({exc.__cause__})" if exc.__cause__ is not None else ""))
                wait = 0.0
                continue
            if msg is None:
                return
            self._failing = 0
            out.append(frame_of(msg))
            wait = 0.0

    def send(self, frame_id: int, data: bytes, timeout: float) -> can.Message:
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                          dlc=len(data), check=False)
        self.bus.send(msg, timeout=timeout)
        return msg


class _SocketIO(FrameIO):
    """What the two socket readers share: a receive socket with SO_RXQ_OVFL and a large
    buffer, batched non-blocking ``recvmsg``, the timestamp and drop count from the
    ancillary data. A subclass sets ``self.sock`` and ``self._size`` and turns one read
    into a frame (``_frame``)."""

    def _setup_socket(self, sock: _socket.socket) -> None:
        self.sock = sock
        sock.setsockopt(_socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        _grow_receive_buffer(sock)
        self._anc = _socket.CMSG_SPACE(_TIMESPEC.size) + _socket.CMSG_SPACE(_U32.size)

    def _count_drops(self, total: int) -> None:
        # The kernel puts the socket's drops since it was opened on each datagram queued
        # after a drop (a 32-bit counter).
        if getattr(self, "kernel_filter", False):
            total -= self._own_sent & 0xFFFFFFFF
        if total > self.dropped:
            self.dropped = total

    def _ancillary(self, ancdata) -> float:
        """The read's kernel timestamp (0.0 when absent); counts the drops it reports."""
        ts = 0.0
        for level, kind, value in ancdata:
            if level == _socket.SOL_SOCKET:
                if kind == SO_TIMESTAMPNS and len(value) >= _TIMESPEC.size:
                    sec, ns = _TIMESPEC.unpack_from(value)
                    ts = sec + ns * 1e-9
                elif kind == SO_RXQ_OVFL and len(value) >= 4:
                    self._count_drops(_U32.unpack_from(value)[0])
        return ts

    def _frame(self, raw: bytes, ancdata, addr) -> tuple | None:
        raise NotImplementedError

    def recv_batch(self, timeout: float, limit: int, out: list) -> None:
        sock = self.sock
        if timeout > 0.0:
            try:
                ready, _, _ = _select.select((sock,), (), (), timeout)
            except (OSError, ValueError) as exc:
                self._error("select", f"cannot wait for the socket: {exc}")
                return
            if not ready:
                return
        recvmsg, size, anc, frame_of_read = sock.recvmsg, self._size, self._anc, self._frame
        for _ in range(limit):
            try:
                raw, ancdata, _flags, addr = recvmsg(size, anc, _socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno in (_errno.EAGAIN, _errno.EWOULDBLOCK):
                    return
                self._error("recv", f"cannot read the socket: {exc}")
                return
            frame = frame_of_read(raw, ancdata, addr)
            if frame is not None:
                self._failing = 0
                out.append(frame)


class UdpMulticastIO(_SocketIO):
    """python-can's udp_multicast read from its socket: datagrams in batches, undecodable
    ones counted (python-can raises for each, the old device slept 10 ms per error), the
    kernel's drop count from SO_RXQ_OVFL, frames sent as one ``sendto`` without a
    can.Message."""

    kind = "udp_multicast"

    @staticmethod
    def handles(bus) -> bool:
        return type(bus).__name__ == "UdpMulticastBus" and hasattr(bus, "_multicast")

    def __init__(self, bus) -> None:
        import msgpack

        super().__init__(bus)
        mc = bus._multicast
        self._setup_socket(mc._socket)
        self.sock.settimeout(None)     # blocking mode: MSG_DONTWAIT reads without a poll
        self._size = 4096
        self._inode = os.fstat(self.sock.fileno()).st_ino
        self._proc = "/proc/net/udp6" if self.sock.family == _socket.AF_INET6 else "/proc/net/udp"
        self._dest = mc._send_destination
        self._unpack = msgpack.unpackb
        self._pack = msgpack.packb
        self._fd = getattr(bus, "_can_protocol", None) is not can.CanProtocol.CAN_20
        # Every member of the group, the sender too, gets each datagram. We send from a
        # socket of our own (its own port) and have the kernel drop what comes from that
        # port before it reaches the receive queue (a socket filter): our echoes then cost
        # neither a read nor room in the queue. Where the filter cannot be set, they are
        # dropped here by their sender's port, before decoding.
        self.echoes = False
        family = self.sock.family
        self.tx = _socket.socket(family, _socket.SOCK_DGRAM)
        hops = _struct.pack("@I", int(getattr(mc, "hop_limit", 1)))
        if family == _socket.AF_INET:
            self.tx.setsockopt(_socket.IPPROTO_IP, _socket.IP_MULTICAST_TTL, hops)
        else:
            self.tx.setsockopt(_socket.IPPROTO_IPV6, _socket.IPV6_MULTICAST_HOPS, hops)
        self.tx.bind(("", 0) if family == _socket.AF_INET else ("::", 0))
        self.src_port = self.tx.getsockname()[1]
        self.kernel_filter = _drop_from_port(self.sock, self.src_port)
        self.echoes_dropped = 0
        # The kernel counts what the filter drops among the socket's drops: one per
        # datagram we sent (counted before it goes out, so the difference never
        # over-counts).
        self._own_sent = 0
        # A sent frame is python-can's message dict, msgpack'ed: the same bytes as
        # packb({"timestamp": t, "arbitration_id": id, ..., "dlc": n, "data": data, ...}),
        # put together from pieces packed once per (id, length) (packing the dict cost
        # more than the sendto).
        self._template = {
            "timestamp": 0.0, "arbitration_id": 0, "is_extended_id": False,
            "is_remote_frame": False, "is_error_frame": False, "channel": None, "dlc": 8,
            "data": b"", "is_fd": False, "bitrate_switch": False,
            "error_state_indicator": False}
        self._pieces: dict[tuple[int, int], tuple[bytes, bytes]] = {}

    def _decode(self, raw: bytes, ts: float):
        try:
            d = self._unpack(raw, raw=False)
            fid = d["arbitration_id"]
            data = d.get("data", b"")
            ext = bool(d.get("is_extended_id", True))
            flags = ((EXTENDED if ext else 0) | (REMOTE if d.get("is_remote_frame") else 0)
                     | (ERROR if d.get("is_error_frame") else 0)
                     | (FD if d.get("is_fd") else 0))
            if not isinstance(data, bytes):
                data = bytes(data)
            if (type(fid) is not int or not 0 <= fid < (1 << (29 if ext else 11))
                    or len(data) > (64 if flags & FD else 8)):
                raise ValueError(f"arbitration_id {fid!r} / {len(data)} data bytes")
        except Exception as exc:  # noqa: BLE001 - anything not a python-can message
            self._error("undecodable datagram",
                        f"undecodable datagram of {len(raw)} bytes ({type(exc).__name__}: "
                        f"{exc})", read_failed=False)
            return None
        if flags & FD and not self._fd:
            return None     # as python-can: FD frames ignored on a bus opened without FD
        return (fid, data, flags, ts, None)

    def _frame(self, raw: bytes, ancdata, addr) -> tuple | None:
        ts = self._ancillary(ancdata)
        if addr and addr[1] == self.src_port:
            self.echoes_dropped += 1        # our own (no kernel filter)
            return None
        return self._decode(raw, ts or _time.time())

    def poll_drops(self) -> None:
        """Read the socket's drop count from /proc/net/udp (the kernel puts it on a
        datagram only when one is queued after the drop)."""
        inode = str(self._inode)
        try:
            with open(self._proc) as fh:
                for line in fh:
                    fields = line.split()
                    if len(fields) > 12 and fields[9] == inode:
                        self._count_drops(int(fields[-1]))
                        return
        except (OSError, ValueError):
            pass

    def close(self) -> None:
        self.tx.close()

    def _pieces_for(self, frame_id: int, size: int) -> tuple[bytes, bytes]:
        """The packed message before the timestamp's 8 bytes, and after them up to the
        data (which ends it but for the fixed tail)."""
        d = dict(self._template, arbitration_id=frame_id, dlc=size, data=bytes(size))
        keys = list(d)
        if len(keys) != 11 or keys[0] != "timestamp" or keys[-4] != "data" or size > 255:
            raise ValueError(f"cannot pre-pack a frame of {size} bytes with keys {keys}")
        pack = self._pack
        head = b"\x8b" + pack("timestamp") + b"\xcb"      # fixmap of 11, float 64
        middle = b"".join(pack(k) + pack(d[k]) for k in keys[1:-4]) + pack("data") + bytes(
            (0xC4, size))                                     # bin 8
        tail = b"".join(pack(k) + pack(d[k]) for k in keys[-3:])
        pieces = (head, middle, tail)
        if len(self._pieces) < 256:
            self._pieces[(frame_id, size)] = pieces
        return pieces

    def packet(self, frame_id: int, data: bytes, timestamp: float) -> bytes:
        """The datagram of one frame (python-can's udp_multicast format)."""
        pieces = self._pieces.get((frame_id, len(data)))
        if pieces is None:
            pieces = self._pieces_for(frame_id, len(data))
        head, middle, tail = pieces
        return b"".join((head, _DOUBLE.pack(timestamp), middle, data, tail))

    def send(self, frame_id: int, data: bytes, timeout: float) -> None:
        packet = self.packet(frame_id, data, _time.time())
        self._own_sent += 1
        try:
            self.tx.sendto(packet, self._dest)
        except OSError as exc:
            self._own_sent -= 1
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc
        return None


class SocketcanIO(_SocketIO):
    """python-can's socketcan read from its raw socket: frames in batches and the kernel's
    count of frames dropped for a full receive queue (SO_RXQ_OVFL). Sending stays
    python-can's."""

    kind = "socketcan"

    @staticmethod
    def handles(bus) -> bool:
        return type(bus).__name__ == "SocketcanBus" and hasattr(bus, "socket")

    def __init__(self, bus) -> None:
        from can.interfaces.socketcan import constants
        from can.interfaces.socketcan.socketcan import dissect_can_frame

        super().__init__(bus)
        self._setup_socket(bus.socket)
        self._dissect = dissect_can_frame
        self._c = constants
        self._size = constants.CANFD_MTU

    def parse(self, cf: bytes, ancdata) -> tuple:
        """A frame tuple from one read of the raw socket (and its ancillary data)."""
        c = self._c
        can_id, _dlc, _flags, data = self._dissect(cf)
        ts = self._ancillary(ancdata)
        ext = bool(can_id & c.CAN_EFF_FLAG)
        flags = ((EXTENDED if ext else 0) | (REMOTE if can_id & c.CAN_RTR_FLAG else 0)
                 | (ERROR if can_id & c.CAN_ERR_FLAG else 0)
                 | (FD if len(cf) == c.CANFD_MTU else 0))
        fid = can_id & (0x1FFFFFFF if ext else 0x7FF)
        return (fid, bytes(data), flags, ts or _time.time(), None)

    def _frame(self, raw: bytes, ancdata, addr) -> tuple | None:
        try:
            return self.parse(raw, ancdata)
        except Exception as exc:  # noqa: BLE001
            self._error("undecodable frame", f"undecodable frame of {len(raw)} bytes: {exc}",
                        read_failed=False)
            return None


class VirtualIO(FrameIO):
    """python-can's virtual bus read from its queue and written to its peers' queues, as
    its own ``recv``/``send`` do, less their cost: ``send`` deep-copies the message for
    every peer (~20 us a frame on the development VM), where a new message made for each
    costs a sixth of that; ``recv`` goes through the bus's generic filtering and logging.
    With filters set on the bus, reading is python-can's own."""

    kind = "virtual"

    @staticmethod
    def handles(bus) -> bool:
        return (type(bus).__name__ == "VirtualBus" and hasattr(bus, "queue")
                and hasattr(bus, "channel") and hasattr(bus, "_check_if_open"))

    def __init__(self, bus) -> None:
        import queue

        super().__init__(bus)
        self._queue = bus.queue
        self._peers = bus.channel           # the queues of every bus on this channel
        self._empty = queue.Empty
        self._full = queue.Full

    def recv_batch(self, timeout: float, limit: int, out: list) -> None:
        bus = self.bus
        if getattr(bus, "_filters", None):
            return FrameIO.recv_batch(self, timeout, limit, out)
        try:
            bus._check_if_open()
            msg = (self._queue.get(timeout=timeout) if timeout > 0.0
                   else self._queue.get_nowait())
        except self._empty:
            return
        except Exception as exc:  # noqa: BLE001 - counted; the device serves on
            self._error(type(exc).__name__, f"{exc}")
            return
        self._failing = 0
        out.append(frame_of(msg))
        get = self._queue.get_nowait
        for _ in range(limit - 1):
            try:
                msg = get()
            except self._empty:
                return
            out.append(frame_of(msg))

    def send(self, frame_id: int, data: bytes, timeout: float) -> None:
        bus = self.bus
        bus._check_if_open()
        own = bus.queue
        echo = bool(bus.receive_own_messages)
        # (python-can: the sent message's own timestamp, 0.0 here, with preserve_timestamps)
        stamp = 0.0 if bus.preserve_timestamps else _time.time()
        channel = bus.channel_id
        all_sent = True
        for peer in list(self._peers):
            if peer is own and not echo:
                continue
            msg = can.Message(timestamp=stamp, arbitration_id=frame_id, data=data,
                              is_extended_id=False, dlc=len(data), channel=channel,
                              is_rx=peer is not own, check=False)
            try:
                peer.put(msg, block=True, timeout=timeout)
            except self._full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
        return None
