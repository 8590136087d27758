"""Frames in and out of a python-can bus at the cost a 1 kHz cycle can afford.

python-can's generic path is made for every backend and pays for it on every frame (python-can
4.6.1):

* ``udp_multicast`` receive: ``select``, ``recvmsg`` with a timestamp in ancillary data, msgpack
  to a dict of eleven keys, ``Message(check=True)`` and the filter loop of ``BusABC.recv``;
  send: a ``Message`` made, packed as a dict, ``sendto``;
* ``virtual`` send: a ``deepcopy`` of the message for every other bus on the channel.

A :class:`BusPort` does the same work on the backends whose transport it knows, without the
layers: on ``udp_multicast`` it reads the bus's own socket with as few system calls as it can (a
look without a wait is a ``poll``, a datagram there is one ``MSG_DONTWAIT`` receive, a wait of
0.1 s or more a blocking receive bounded by ``SO_RCVTIMEO``, a shorter one ``select``) and gives the
usual frame as a tuple without a ``can.Message`` (:meth:`BusPort.recv_frame`); it writes
python-can's datagram format directly (the same bytes as ``pack_message``, checked byte for byte
by the tests) from a socket of its own, connected to the group, whose datagrams the bus's socket
filters out (multicast loopback hands every sender its own frames back: each
would cost this process a wake-up, a receive and a decode, and the drives send four a cycle); on ``virtual`` it puts one message per
receiver into python-can's queues as ``VirtualBus.send`` does, without the deep copy, and takes
from its own queue. Every other backend (socketcan, pcan, ...) gets python-can's ``recv``/``send``
unchanged (what the ports buy: ``tools/bench``'s ``lockstep_cycles_per_s.virtual`` against
``virtual_python_can``). The received messages are ``can.Message`` objects as python-can would deliver them
(``is_rx`` True, ``timestamp`` the receive time, ``time.time()``), so everything downstream
(recording, routing) is unchanged. A port never changes the bus's settings (blocking mode,
python-can's filters; a bus with filters set gets the generic path, which applies them) except
on ``udp_multicast`` for that socket filter, which hides from the bus only what its port sent, and
the socket's receive timeout, which bounds only blocking receives (python-can never makes one: it
selects first).

The port reads private attributes of python-can's two bus classes (``_multicast._socket``,
``_send_destination``; ``queue``, ``channel``); :func:`open_port` checks them and falls back to
the generic path, with a debug log line, when a python-can version lacks them.
"""

from __future__ import annotations

import logging
import os
import queue
import select
import socket
import struct
import time
from collections.abc import Callable

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.virtual import VirtualBus

log = logging.getLogger(__name__)

_new_message = can.Message.__new__

#: what :meth:`BusPort.recv_frame` gives: ``(cob_id, data, timestamp)`` or python-can's message
Received = tuple[int, bytes, float] | can.Message


def make_message(cob_id: int, data: bytes | bytearray, timestamp: float, *, is_rx: bool,
                 channel: can.typechecking.Channel | None = None) -> can.Message:
    """An 11-bit classic data frame as a ``can.Message``, without ``Message.__init__``'s argument
    handling (a tenth of its cost): for frames already known valid (``cob_id`` <= 0x7FF, <= 8 bytes)."""
    m = _new_message(can.Message)
    m.timestamp = timestamp
    m.arbitration_id = cob_id
    m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = channel
    m.dlc = len(data)
    m.data = data if isinstance(data, bytearray) else bytearray(data)
    m.is_fd = False
    m.is_rx = is_rx
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


class BusPort:
    """python-can's own path (any backend): ``recv`` and ``send`` of the bus.

    Attributes:
        bus: the python-can bus (not owned: the port never shuts it down).
        kind: ``"generic"``, ``"udp_multicast"`` or ``"virtual"``: which path this port takes.
    """

    kind = "generic"
    #: whether the frames sent through this port come back to this bus (python-can's
    #: ``udp_multicast`` loops them back; see :class:`UdpMulticastPort`)
    echoes_sent = True

    def __init__(self, bus: can.BusABC):
        self.bus = bus

    def recv(self, timeout_s: float | None, *, expect_wait: bool = False) -> can.Message | None:
        """The next frame, waiting up to ``timeout_s`` (0: do not wait; None: forever); None on timeout.

        ``expect_wait``: the caller knows that nothing is likely to be there yet (a port whose
        transport costs a system call per look then waits first instead of looking first).

        Raises: whatever the backend raises (python-can's ``CanOperationError`` and the like)."""
        return self.bus.recv(timeout_s)

    def recv_frame(self, timeout_s: float | None, *, expect_wait: bool = False) -> Received | None:
        """As :meth:`recv`, except that a port that reads the usual frame cheaper without a
        ``can.Message`` gives it as a tuple ``(cob_id, data, timestamp)``: an 11-bit classic data
        frame (``data`` 0..8 bytes; ``timestamp`` the receive time, ``time.time()``). Anything else, and everything on this generic port, is the message."""
        return self.recv(timeout_s, expect_wait=expect_wait)

    def send(self, msg: can.Message) -> None:
        """Put ``msg`` on the bus (python-can's ``send``; raises what it raises)."""
        self.bus.send(msg)

    def send_frame(self, cob_id: int, data: bytes, timestamp: float = 0.0) -> None:
        """Put an 11-bit data frame on the bus (``cob_id`` <= 0x7FF and <= 8 bytes, not checked)."""
        self.send(make_message(cob_id, data, timestamp, is_rx=False))


# --- udp_multicast ----------------------------------------------------------------------------
def _mp_str(s: str) -> bytes:
    b = s.encode()
    assert len(b) < 32
    return bytes([0xA0 | len(b)]) + b


def _mp_uint(v: int) -> bytes:
    if v < 0x80:
        return bytes([v])
    if v <= 0xFF:
        return b"\xcc" + bytes([v])
    if v <= 0xFFFF:
        return b"\xcd" + v.to_bytes(2, "big")
    return b"\xce" + v.to_bytes(4, "big")


_F64 = struct.Struct(">d")
# python-can's pack_message: a map of these eleven keys in this order (use_bin_type=True), here
# for an 11-bit classic data frame with no channel
_HEAD = b"\x8b" + _mp_str("timestamp") + b"\xcb"
_MID = _mp_str("arbitration_id")
_FLAGS = (_mp_str("is_extended_id") + b"\xc2" + _mp_str("is_remote_frame") + b"\xc2"
          + _mp_str("is_error_frame") + b"\xc2" + _mp_str("channel") + b"\xc0" + _mp_str("dlc"))
_DATA = _mp_str("data") + b"\xc4"
_TAIL = _mp_str("is_fd") + b"\xc2" + _mp_str("bitrate_switch") + b"\xc2" + _mp_str("error_state_indicator") + b"\xc2"
_COB = [_mp_uint(c) for c in range(0x800)]
_LEN = [_mp_uint(n) + _DATA + bytes([n]) for n in range(9)]
_MID_AT = len(_HEAD) + 8
_ID_AT = _MID_AT + len(_MID)  # where the identifier starts in a datagram of python-can's
_FLAGS_LEN = [_FLAGS + x for x in _LEN]  # from the end of the identifier to the data
_DLC_AT = len(_FLAGS)  # the length, after the identifier
_DATA_AT = len(_FLAGS_LEN[0])  # the data, after the identifier
_MIN_LEN = _ID_AT + 1 + _DATA_AT + len(_TAIL) - 1


def pack_frame(cob_id: int, data: bytes | bytearray, timestamp: float) -> bytes:
    """python-can's ``udp_multicast`` datagram of an 11-bit classic data frame (equal, byte for
    byte, to ``pack_message`` of the same ``can.Message`` with ``channel=None``)."""
    return b"".join((_HEAD, _F64.pack(timestamp), _MID, _COB[cob_id], _FLAGS, _LEN[len(data)], data, _TAIL))


#: the shortest wait that a udp_multicast port makes with a blocking receive and SO_RCVTIMEO (s; see
#: UdpMulticastPort._recv_blocking), shorter ones wait on select
_BLOCKING_MIN_S = 0.1

#: Linux SO_ATTACH_FILTER (asm-generic/socket.h; the socket module does not name it)
_SO_ATTACH_FILTER = 26


def _drop_source_port(port: int) -> bytes:
    """A classic BPF socket filter (struct sock_filter[]) that drops UDP datagrams whose source
    port is ``port`` and keeps the rest: on a UDP socket the filter sees the datagram from its
    UDP header on, whose first half-word is the source port."""
    ins = struct.Struct("HBBI")
    return b"".join((ins.pack(0x28, 0, 0, 0),  # ldh [0]
                     ins.pack(0x15, 0, 1, port),  # jeq #port, next, skip one
                     ins.pack(0x06, 0, 0, 0),  # ret #0: dropped
                     ins.pack(0x06, 0, 0, 0xFFFFFFFF)))  # ret #-1: kept whole


class UdpMulticastPort(BusPort):
    """python-can's ``udp_multicast`` bus, read on its socket and written on a socket of the port's
    own (see the module docstring).

    Sending from a socket of its own is what lets the bus not hear itself: every datagram of the
    port leaves from that socket's port number, and a socket filter on the bus's socket drops
    the datagrams from it before they are queued, so the copies multicast loopback makes of the
    port's frames never wake this process nor cost it a receive (the other processes of the group
    get them as ever: python-can's receivers ignore the source port). ``echoes_sent`` says
    whether that took (Linux); elsewhere the port sends on the bus's socket and the copies come
    back as with python-can's own ``send``. Frames sent with the bus's own ``send`` (python-can's
    periodic tasks) come back in either case.
    """

    kind = "udp_multicast"

    def __init__(self, bus: UdpMulticastBus):
        super().__init__(bus)
        mc = bus._multicast  # noqa: SLF001 - checked by open_port
        self._setup_receive(mc._socket, mc.max_buffer, fd_ok=bus.protocol is can.CanProtocol.CAN_FD)  # noqa: SLF001
        self._dest = mc._send_destination  # noqa: SLF001
        self._tx = self._sock
        self._filter_buf: object = None  # the filter program, alive as long as the port
        self.echoes_sent = True
        try:
            self._tx, self._filter_buf = self._own_sender(mc)
            self.echoes_sent = False
        except (OSError, AttributeError, ValueError) as exc:  # not Linux, or no filter: the bus's socket
            log.debug("udp_multicast: own frames come back (%s)", exc)
        # the port's own socket is connected to the group: a send then names no address (none
        # parsed, no route looked up per datagram); the bus's socket, shared with python-can, is not
        dest, tx = self._dest, self._tx
        self._out: Callable[[bytes], int] = tx.send if tx is not self._sock else lambda d: tx.sendto(d, dest)

    def _setup_receive(self, sock: socket.socket, max_buffer: int, *, fd_ok: bool) -> None:
        # the receiving side alone (the tests give it a socket of their own)
        self._sock = sock
        self._max = max_buffer
        self._fd_ok = fd_ok
        import msgpack  # type: ignore[import-untyped]  # python-can's dependency of this backend

        self._unpackb: Callable[..., object] = msgpack.unpackb
        # a look without a wait (timeout 0) asks poll first: 'nothing there' is then one system
        # call without a failed receive and its Python exception (the cycle looks once before
        # every SYNC, and there is usually nothing)
        self._fd = sock.fileno()
        poller = select.poll()
        poller.register(self._fd, select.POLLIN)
        self._poll = poller.poll
        self._rcvtimeo_s = 0.0  # the socket's SO_RCVTIMEO as the port set it (0: not set, the default)

    def _own_sender(self, mc) -> tuple[socket.socket, object]:
        import ctypes
        import weakref

        tx = socket.socket(self._sock.family, socket.SOCK_DGRAM)
        try:
            hops = struct.pack("@I", mc.hop_limit)  # as python-can sets its socket
            if self._sock.family == socket.AF_INET:
                tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
            else:
                tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
            tx.bind(("", 0) if self._sock.family == socket.AF_INET else ("::", 0))
            tx.connect(self._dest)
            program = _drop_source_port(tx.getsockname()[1])
            buf = ctypes.create_string_buffer(program, len(program))
            fprog = struct.pack("HL", len(program) // 8, ctypes.addressof(buf))  # struct sock_fprog
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER, fprog)
        except BaseException:
            tx.close()
            raise
        weakref.finalize(self, tx.close)
        return tx, buf

    def recv(self, timeout_s: float | None, *, expect_wait: bool = False) -> can.Message | None:
        got = self.recv_frame(timeout_s, expect_wait=expect_wait)
        if isinstance(got, tuple):
            return make_message(got[0], got[1], got[2], is_rx=True)
        return got

    def recv_frame(self, timeout_s: float | None, *, expect_wait: bool = False) -> Received | None:
        sock, parse = self._sock, self._parse
        if timeout_s is not None and timeout_s <= 0.0:
            # a look: poll says whether there is anything (a closed socket has fileno -1: its
            # receive below raises python-can's error)
            if sock.fileno() == self._fd and not self._poll(0):
                return None
            while True:
                raw = self._look(sock)
                if raw is None:
                    return None
                got = parse(raw)
                if got is not None:
                    return got
                # an FD frame on a classic bus: dropped, as python-can drops it
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        left = timeout_s
        look = not expect_wait  # expect_wait: the first look would only say 'nothing yet'
        while True:
            raw = None
            if left is not None and left >= _BLOCKING_MIN_S and sock.gettimeout() is None:
                raw = self._recv_blocking(sock, left)  # a frame there is returned at once
            elif look:
                raw = self._look(sock)
            look = True
            if raw is None:  # nothing yet: wait on select for what is left of the timeout
                if deadline is not None:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        return None
                try:
                    ready, _, _ = select.select((sock,), (), (), left)
                except (OSError, ValueError) as exc:  # ValueError: a closed socket (fileno -1)
                    raise can.CanOperationError(f"Failed to wait for IP/UDP socket: {exc}") from exc
                if not ready:
                    return None
                continue
            got = parse(raw)
            if got is not None:
                return got
            # an FD frame on a classic bus: dropped, as python-can drops it
            if deadline is not None:
                left = deadline - time.monotonic()

    def _look(self, sock: socket.socket) -> bytes | None:
        """The next datagram if one is there, else None at once."""
        if sock.gettimeout() is not None and sock.fileno() == self._fd and not self._poll(0):
            return None  # a socket in timeout mode (python-can's send with a timeout): its recv would wait first
        try:
            return sock.recv(self._max, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as exc:
            raise can.CanOperationError(f"failed to receive from the udp_multicast socket: {exc}") from exc

    def _recv_blocking(self, sock: socket.socket, left_s: float) -> bytes | None:
        """One datagram from a receive that blocks until one comes (one system call, where a look,
        select and a receive are three), at most the socket's receive timeout (SO_RCVTIMEO, kept
        between 40 % and 80 % of ``left_s``, set when it is not); None when that passed with
        nothing (the caller waits for the rest of ``left_s`` on select), or where the socket
        cannot wait so (non-blocking: a python-can send with a timeout made it so; closed).

        The kernel counts that timeout in jiffies on its coarse timer wheel (late by up to an
        eighth of it and a jiffy), so this is only for waits of 0.1 s or more (_BLOCKING_MIN_S:
        a jiffy is 10 ms at most): the lockstep cycle's, not realtime's sub-millisecond ones. The
        option only bounds blocking receives, which python-can never makes on this socket (it
        selects first). A signal whose handler returns (does not raise) restarts the receive with
        the whole timeout: the wait can then be longer than ``left_s``."""
        t = self._rcvtimeo_s
        if not 0.4 * left_s <= t <= 0.8 * left_s:
            usec = int(0.6 * left_s * 1e6)
            if sock.fileno() != self._fd:
                return None
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                struct.pack("@ll", usec // 1_000_000, usec % 1_000_000))
            except OSError:
                return None
            self._rcvtimeo_s = usec * 1e-6
        try:
            return sock.recv(self._max)
        except BlockingIOError:
            return None
        except OSError as exc:
            raise can.CanOperationError(f"failed to receive from the udp_multicast socket: {exc}") from exc

    def _decode(self, raw: bytes) -> can.Message | None:
        """The message of one datagram as python-can's receive gives it (None: an FD frame on a
        classic bus, dropped); raises ``CanOperationError`` for what python-can cannot unpack."""
        got = self._parse(raw)
        if isinstance(got, tuple):
            return make_message(got[0], got[1], got[2], is_rx=True)
        return got

    def _parse(self, raw: bytes) -> Received | None:
        # the usual datagram (ours, or python-can's of a classic 11-bit data frame): read in place,
        # every byte outside the identifier, the length and the data compared with the template
        n = len(raw)
        if n > _MIN_LEN:
            b0 = raw[_ID_AT]
            if b0 < 0x80:
                cob, i = b0, _ID_AT + 1
            elif b0 == 0xCD:
                cob, i = (raw[_ID_AT + 1] << 8) | raw[_ID_AT + 2], _ID_AT + 3
            elif b0 == 0xCC:
                cob, i = raw[_ID_AT + 1], _ID_AT + 2
            else:
                cob, i = 0x800, 0
            dlc = raw[i + _DLC_AT] if i else 99
            if (dlc <= 8 and cob <= 0x7FF and n == i + _DATA_AT + dlc + len(_TAIL) and raw.startswith(_HEAD)
                    and raw.startswith(_MID, _MID_AT) and raw.startswith(_FLAGS_LEN[dlc], i) and raw.endswith(_TAIL)):
                return cob, raw[i + _DATA_AT:n - len(_TAIL)], time.time()
        # anything else (extended, remote, error, FD frames, a channel): python-can's own decoding
        now = time.time()
        try:
            fields = self._unpackb(raw, raw=False)
            if not isinstance(fields, dict):
                raise TypeError(f"a {type(fields).__name__}, not a map")
            fields["timestamp"] = now
            msg = can.Message(check=True, **fields)
        except Exception as exc:  # noqa: BLE001 - python-can raises the same for any bad datagram
            raise can.CanOperationError("could not unpack received message") from exc
        if msg.is_fd and not self._fd_ok:
            return None
        msg.is_rx = True
        return msg

    def send(self, msg: can.Message) -> None:
        if (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd
                or msg.channel is not None or msg.arbitration_id > 0x7FF or len(msg.data) > 8 or msg.dlc != len(msg.data)):
            if msg.is_fd and not self._fd_ok:
                raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
            from can.interfaces.udp_multicast.utils import pack_message

            self._sendto(pack_message(msg))  # python-can's own datagram, from the port's socket
            return
        self._sendto(pack_frame(msg.arbitration_id, msg.data, msg.timestamp))

    def send_frame(self, cob_id: int, data: bytes, timestamp: float = 0.0) -> None:
        self._sendto(pack_frame(cob_id, data, timestamp))

    def _sendto(self, datagram: bytes) -> None:
        try:
            sent = self._out(datagram)
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc
        if sent < len(datagram):
            raise can.CanTimeoutError()


# --- virtual ----------------------------------------------------------------------------------
#: the receive queues of virtual buses whose frames from a port are handled on the sender's
#: thread (see :meth:`VirtualPort.deliver_inline`), with their handler
_INLINE: dict[queue.Queue, Callable[[can.Message], None]] = {}


class VirtualPort(BusPort):
    """python-can's ``virtual`` bus: its queues, without the deep copy per receiver."""

    kind = "virtual"
    bus: VirtualBus

    def __init__(self, bus: VirtualBus):
        super().__init__(bus)
        self._queue: queue.Queue[can.Message] = bus.queue
        self._channel: list[queue.Queue[can.Message]] = bus.channel
        self._inline: Callable[[can.Message], None] | None = None

    def deliver_inline(self, handler: Callable[[can.Message], None] | None) -> None:
        """Frames that another port sends to this bus are handed to ``handler`` on the sender's
        thread, before its ``send_frame`` returns, instead of being queued (None: queued again).

        For a peer that only reacts to what it receives, in one process, in lockstep (the emulated
        drives): a cycle then runs on one thread, with no hand-over between threads (each one a
        sleep, a wake-up and the interpreter lock passed on; ``tools/bench`` reports the lockstep
        rate with and without the ports). Frames that python-can sends itself (``bus.send``, its
        periodic tasks) are queued as before, so the receiver still reads its queue. Every other
        bus of the channel has the frame queued before the handler runs, so that no answer
        overtakes it anywhere. A bus that delivers inline never delivers inline to another one (it
        queues), so that two such receivers never call each other; ``handler`` must not block on
        the sender (it runs under the sender's locks) and must not raise.
        """
        if handler is None:
            _INLINE.pop(self._queue, None)
        else:
            _INLINE[self._queue] = handler
        self._inline = handler

    def recv(self, timeout_s: float | None, *, expect_wait: bool = False) -> can.Message | None:
        bus = self.bus
        if not bus._open:  # noqa: SLF001 - python-can raises for a closed bus
            raise can.CanOperationError("Cannot operate on a closed bus")
        try:
            if timeout_s is not None and timeout_s <= 0.0:
                return self._queue.get_nowait()
            return self._queue.get(True, timeout_s)
        except queue.Empty:
            return None

    def send(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd or len(msg.data) > 8:
            self.bus.send(msg)
            return
        self.send_frame(msg.arbitration_id, bytes(msg.data), msg.timestamp)

    def send_frame(self, cob_id: int, data: bytes, timestamp: float = 0.0) -> None:
        bus = self.bus
        if not bus._open:  # noqa: SLF001
            raise can.CanOperationError("Cannot operate on a closed bus")
        assert isinstance(bus, VirtualBus)
        stamp = timestamp if bus.preserve_timestamps else time.time()
        own, echo, chan = self._queue, bus.receive_own_messages, bus.channel_id
        inline = _INLINE if self._inline is None else {}
        handlers = []
        full = False
        for q in self._channel:
            if q is own and not echo:
                continue
            msg = make_message(cob_id, data, stamp, is_rx=q is not own, channel=chan)
            handler = inline.get(q)
            if handler is not None:
                handlers.append((handler, msg))
                continue
            try:
                q.put(msg)
            except queue.Full:
                full = True
        # the inline receivers last: every other bus has this frame before any answer to it
        for handler, msg in handlers:
            handler(msg)
        if full:
            raise can.CanOperationError("Could not send message to one or more recipients")


#: ``HILBRIDGE_BUSPORT=generic`` in the environment: python-can's own path everywhere (a check
#: that a problem is not the port's, and the "before" of the benchmark)
GENERIC_ENV = "HILBRIDGE_BUSPORT"
#: where a udp_multicast bus keeps its port (see open_port)
_PORT_ATTR = "_hilbridge_port"


def open_port(bus: can.BusABC) -> BusPort:
    """The cheapest port for ``bus`` (see the module docstring); python-can's path where in doubt."""
    filters = getattr(bus, "_filters", None)
    if filters or os.environ.get(GENERIC_ENV) == "generic":
        return BusPort(bus)  # python-can applies the filters in BusABC.recv
    try:
        if type(bus) is UdpMulticastBus:
            mc = bus._multicast  # noqa: SLF001
            if isinstance(mc._socket, socket.socket) and mc._send_destination and mc.max_buffer > 0:  # noqa: SLF001
                # one port per bus, as long as the bus: its socket filter names the port's sending
                # socket, which must stay open (its port number taken) while the filter is there
                port = getattr(bus, _PORT_ATTR, None)
                if port is None:
                    port = UdpMulticastPort(bus)
                    setattr(bus, _PORT_ATTR, port)
                return port
        elif type(bus) is VirtualBus:
            if isinstance(bus.queue, queue.Queue) and isinstance(bus.channel, list):
                return VirtualPort(bus)
    except AttributeError as exc:  # another python-can version: its own path
        log.debug("no fast path for %s: %s", type(bus).__name__, exc)
    return BusPort(bus)
