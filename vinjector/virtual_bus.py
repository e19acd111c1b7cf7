"""An in-process CAN bus on virtual time (``vinjector.clock.VirtualClock``).

Like python-can's ``virtual`` interface, every endpoint on a channel receives what the
others send; unlike it, a frame is not handed over through a queue that another thread
polls, but delivered by an event of the channel's clock at the sending time: the device
and the ECU side run on one thread, in one order of events, whatever the machine's load.

Endpoints are python-can buses (``can.BusABC``): ``send`` and ``recv`` work as usual, and
``recv(timeout)`` advances virtual time while it waits, so ECU code written against
python-can runs on it unchanged (from one thread: no ``can.Notifier``). The device and
``EcuClient`` register a frame listener instead of polling (``set_frame_listener``: frames
as tuples, no ``can.Message`` made for them) and send with ``send_data``. Delivery takes no
time (as on python-can's virtual bus); arbitration and bit timing are not modelled.
"""

from __future__ import annotations

import collections
import weakref
from typing import Any, Callable

import can

from vinjector.bus import EXTENDED, FrameIO, bus_config, frame_flags, message_of
from vinjector.clock import ClockError, VirtualClock, WallClock, make_clock

_CHANNEL_CLOCKS: "weakref.WeakValueDictionary[Any, VirtualClock]" = weakref.WeakValueDictionary()


def channel_clock(channel: Any) -> VirtualClock:
    """The virtual clock of an in-process channel: made by the first endpoint that asks,
    shared by all that ask while it lives (so a device and an ECU opened on the same
    channel with ``clock="virtual"`` share one time)."""
    clock = _CHANNEL_CLOCKS.get(channel)
    if clock is None:
        clock = VirtualClock()
        _CHANNEL_CLOCKS[channel] = clock
    return clock


class VirtualTimeBus(can.BusABC):
    """One endpoint on ``channel`` of ``clock`` (default: the channel's shared clock)."""

    def __init__(self, channel: Any = "vinjector", clock: VirtualClock | None = None,
                 receive_own_messages: bool = False, **kwargs: Any) -> None:
        self.clock = clock if clock is not None else channel_clock(channel)
        if clock is not None and channel not in _CHANNEL_CLOCKS:
            _CHANNEL_CLOCKS[channel] = clock
        self.channel = channel
        self.channel_info = f"virtual-time channel {channel!r}"
        self.receive_own_messages = bool(receive_own_messages)
        self._queue: collections.deque[can.Message] = collections.deque()
        self._listener: Callable[[can.Message], None] | None = None
        self._frame_listener: Callable[[tuple], None] | None = None
        self._open = True
        self._peers = self.clock.channels.setdefault(channel, [])
        self._peers.append(self)
        super().__init__(channel=channel, **kwargs)

    def set_listener(self, listener: Callable[[can.Message], None] | None) -> None:
        """Have every frame delivered by calling ``listener(msg)`` (in the delivery event)
        instead of queueing it for ``recv``; None: queue again."""
        self._listener = listener

    def set_frame_listener(self, listener: Callable[[tuple], None] | None) -> None:
        """Like ``set_listener``, with frames as ``vinjector.bus`` frame tuples
        ``(id, data, flags, timestamp, None)``: no ``can.Message`` is made for this
        endpoint (the device's receive path). None: queue again."""
        self._frame_listener = listener

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        data = bytes(msg.data)
        flags = frame_flags(msg)
        # A frame tuple says all of a classic data frame; anything more rides along whole.
        plain = not (flags & ~EXTENDED or msg.bitrate_switch or msg.error_state_indicator
                     or msg.dlc != len(data))
        self._fan_out(msg.arbitration_id, data, flags, plain, msg)

    def _fan_out(self, frame_id: int, data: bytes, flags: int, plain: bool,
                 msg: can.Message | None) -> None:
        """Schedule the frame for delivery, now, to every receiver: as a frame tuple to a
        frame listener (with the receiver's copy of ``msg`` in it unless the frame is
        ``plain``), as that copy to the others (``msg`` None: a classic data frame)."""
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        clock = self.clock
        stamp = clock.time_s()
        for peer in self._peers:
            if peer is self and not self.receive_own_messages:
                continue
            is_rx = peer is not self
            if peer._frame_listener is not None:
                clock.call_soon(peer._deliver_frame, (
                    frame_id, data, flags, stamp,
                    None if plain and is_rx else self._copy(frame_id, data, msg, stamp, is_rx)))
            else:
                clock.call_soon(peer._deliver, self._copy(frame_id, data, msg, stamp, is_rx))

    def _copy(self, frame_id: int, data: bytes, msg: can.Message | None, stamp: float,
              is_rx: bool) -> can.Message:
        """The message one receiver gets of a frame sent (``msg`` None: ``send_data``'s
        classic data frame)."""
        if msg is None:
            return can.Message(timestamp=stamp, arbitration_id=frame_id, is_extended_id=False,
                               channel=self.channel, dlc=len(data), data=data, is_rx=is_rx,
                               check=False)
        return can.Message(
            timestamp=stamp, arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, channel=self.channel, dlc=msg.dlc,
            data=data, is_fd=msg.is_fd, is_rx=is_rx, bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator, check=False)

    def send_data(self, arbitration_id: int, data: bytes) -> None:
        """Send a classic 11-bit data frame given as its ID and bytes: one message per
        receiver that reads messages, none for a frame listener (the device's and
        ``EcuClient``'s path)."""
        self._fan_out(arbitration_id, data, 0, True, None)

    def frame_io(self) -> FrameIO:
        """The device's frame I/O on this bus (``bus.FrameIO.open`` asks for it): sends
        without an intermediate message; frames are pushed (``set_listener``), not read."""
        return _VirtualTimeIO(self)

    def _deliver_frame(self, frame: tuple) -> None:
        if not self._open:
            return
        listener = self._frame_listener
        if listener is not None:
            listener(frame)
        else:
            # the frame listener was taken away after the frame was sent: queued (or
            # listened to) as a message, as a frame sent now would be
            self._deliver(message_of(frame, self.channel))

    def _deliver(self, msg: can.Message) -> None:
        if not self._open:
            return
        listener = self._listener
        if listener is not None:
            listener(msg)
        else:
            self._queue.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame that passes the filters, waiting up to ``timeout`` s of virtual
        time (None: until one comes). ``BusABC.recv`` would count the timeout on the wall
        clock: a timeout would then last many simulated ones, a filtered-out frame restart
        it."""
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._queue

        def ready() -> bool:
            while queue and not self._matches_filters(queue[0]):
                queue.popleft()
            return bool(queue)

        if not ready():
            if timeout is None:
                if not self.clock.run_until(None, ready):
                    raise ClockError(f"recv() on {self.channel_info} with no timeout and "
                                     "nothing is scheduled on its virtual clock: no frame "
                                     "can ever come")
            elif timeout > 0:
                self.clock.wait_for(ready, timeout)
            else:
                self.clock.run_due()
                ready()
        if queue:
            return queue.popleft(), True
        return None, True

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            try:
                self._peers.remove(self)
            except ValueError:  # pragma: no cover
                pass
        super().shutdown()


def bus_on_clock(bus: can.BusABC | None, interface: str | None, channel: Any,
                 clock: Any) -> tuple[can.BusABC | None, "WallClock | VirtualClock", bool]:
    """``(bus, clock, opened)`` for a device's or an ECU client's arguments: ``clock``
    None/"wall" keeps ``bus`` (None: the caller opens one from interface/channel);
    "virtual" or a ``VirtualClock`` opens a ``VirtualTimeBus`` on the in-process channel
    (``opened`` True: the caller shuts it down), sharing the channel's clock; a
    ``VirtualTimeBus`` given brings its clock. Virtual time on any other interface is a
    ValueError: a real bus runs on the wall clock."""
    if isinstance(bus, VirtualTimeBus):
        if clock not in (None, "virtual", bus.clock):
            raise ValueError(f"clock = {clock!r}: the bus given runs on its own virtual "
                             "clock; pass clock=None or that clock")
        return bus, bus.clock, False
    if not (clock == "virtual" or isinstance(clock, VirtualClock)):
        return bus, make_clock(clock), False
    if bus is not None:
        raise ValueError(f"clock = 'virtual' needs the in-process bus; the bus given is "
                         f"{type(bus).__name__}, which runs on the wall clock")
    config = bus_config(interface, channel)
    if config.get("interface") != "virtual":
        raise ValueError(f"clock = 'virtual' works only on the in-process bus (interface "
                         f"'virtual'); interface {config.get('interface')!r} runs on the "
                         "wall clock")
    name = config.get("channel", "vinjector")
    shared = clock if isinstance(clock, VirtualClock) else channel_clock(name)
    return VirtualTimeBus(name, clock=shared), shared, True


class _VirtualTimeIO(FrameIO):
    """``FrameIO`` on a ``VirtualTimeBus``: ``send`` goes straight to the receivers."""

    kind = "virtual time"

    def send(self, frame_id: int, data: bytes, timeout: float) -> None:
        self.bus.send_data(frame_id, data)
