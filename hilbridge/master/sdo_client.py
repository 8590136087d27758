"""SDO client (CiA 301 §7.2.4): expedited, segmented and block upload/download with a timeout per frame.

All frames are built and parsed by :mod:`hilbridge.protocol.codec`; this module only does the
conversation: send a request, wait for the answer of the server on 0x580 + node, check it,
continue. A server abort raises :class:`SdoAbortError` with the server's code; a wrong answer
(wrong service, toggle or size) aborts the transfer locally and raises the same error with the
code the client sent; an answer or abort naming another object is a late answer of an earlier
transfer and is dropped (the wait goes on); no answer in time sends abort 0x05040000 and raises
:class:`SdoTimeoutError`; a failing bus raises :class:`BusError` at once (the network wakes the
wait). Every error names the node and the object.

:meth:`SdoClient.read` and :meth:`SdoClient.write` take the size and signedness of an object
from the node's object dictionary (the EDS, :func:`hilbridge.protocol.od.load_dictionary`);
``upload`` and ``download`` move raw bytes, for objects the dictionary lacks.

canopen's ``SdoClient`` is not used: its abort frame leaves index and sub-index zero (the
scripted conversations check CiA 301's multiplexer byte for byte), and it only waits on its own
queue, while in the cyclic phase this client receives on the calling thread (``Network.poll``).
"""

from __future__ import annotations

import functools
import queue
import time
from pathlib import Path

from hilbridge.errors import HilbridgeError, ProtocolError, SdoAbortError, SdoTimeoutError, UnknownObjectError
from hilbridge.protocol import codec, sdo_block
from hilbridge.protocol.codec import SdoKind, SdoMessage
from hilbridge.protocol.sdo_block import BlockKind, BlockMessage
from hilbridge.protocol.constants import FunctionCode, SdoAbort, describe
from hilbridge.protocol.frames import Frame
from hilbridge.protocol.od import DeviceDictionary, ObjectInfo, load_dictionary

from .network import Network


@functools.lru_cache(maxsize=None)
def dictionary_for(node_id: int, eds_path: str | Path | None = None) -> DeviceDictionary:
    """The object dictionary of ``node_id`` from the EDS (default: the hilbridge joint drive's),
    parsed once per node and file (the records are immutable)."""
    return load_dictionary(node_id, eds_path)


#: the server's answers that name their object (index, sub-index)
_NAMED_ANSWERS = (SdoKind.UPLOAD_INITIATE_RESPONSE, SdoKind.DOWNLOAD_INITIATE_RESPONSE, SdoKind.ABORT)


class SdoClient:
    """The SDO client of the master for one server node.

    Args:
        network: the started network.
        node_id: the server's node id (1..127).
        timeout_s: how long to wait for each answer of the server (s).
        dictionary: the server's object dictionary; None: the hilbridge joint drive's EDS.
    """

    #: default response timeout (s); CiA 301 leaves it to the application, drives answer in < 10 ms
    TIMEOUT_S = 0.5

    def __init__(self, network: Network, node_id: int, *, timeout_s: float | None = None,
                 dictionary: DeviceDictionary | None = None):
        self.network = network
        self.node_id = node_id
        self.timeout_s = self.TIMEOUT_S if timeout_s is None else timeout_s
        self._dictionary = dictionary
        #: answers dropped as the late answers of earlier, timed-out transfers (see ``_receive``)
        self.late_answers = 0
        self._rx: queue.Queue[Frame | None] = queue.Queue()  # None: woken for a bus error
        self._cob_rx = FunctionCode.SDO_TX + node_id  # server -> client
        network.subscribe(self._cob_rx, self._on_frame)
        network.watch_bus_errors(self._wake)

    def close(self) -> None:
        self.network.unsubscribe(self._cob_rx, self._on_frame)
        self.network.unwatch_bus_errors(self._wake)

    def _on_frame(self, frame: Frame, _stamp: float) -> None:
        self._rx.put(frame)

    def _wake(self) -> None:
        self._rx.put(None)

    # --- values, typed by the object dictionary ----------------------------------------------
    @property
    def dictionary(self) -> DeviceDictionary:
        if self._dictionary is None:
            self._dictionary = dictionary_for(self.node_id)
        return self._dictionary

    def object_info(self, index: int, sub: int = 0) -> ObjectInfo:
        """The dictionary's record of an object.

        Raises:
            UnknownObjectError: the dictionary has no such object (node and object named).
        """
        info = self.dictionary.get(index, sub)
        if info is None:
            raise UnknownObjectError(self.node_id, index, sub)
        return info

    def read(self, index: int, sub: int = 0) -> int:
        """Upload an integer object, its size and signedness from the dictionary.

        A server may answer more bytes than the type has (some send 4 for any expedited
        object); the extra bytes are dropped, as canopen does. Fewer is an error.
        """
        info = self._integer(index, sub)
        data = self.upload(index, sub)
        size = (info.bit_length or 0) // 8
        if len(data) < size:
            raise ProtocolError(f"node {self.node_id}: 0x{index:04X}:{sub:02X} ({info.name}) answered "
                                f"{len(data)} byte(s), the dictionary says {size}")
        return int.from_bytes(data[:size], "little", signed=info.signed)

    def write(self, index: int, sub: int, value: int) -> None:
        """Download an integer object, its size and signedness from the dictionary.

        Raises:
            ProtocolError: the value does not fit the object's type (nothing is sent).
        """
        info = self._integer(index, sub)
        value = int(value)
        low, high = info.type_min, info.type_max
        assert low is not None and high is not None  # _integer checked the type
        if not low <= value <= high:
            raise ProtocolError(f"node {self.node_id}: 0x{index:04X}:{sub:02X} ({info.name}): {value} does not fit "
                                f"its type ({info.bit_length}-bit {'signed' if info.signed else 'unsigned'}, "
                                f"{low}..{high})")
        self.download(index, sub, value.to_bytes((info.bit_length or 0) // 8, "little", signed=info.signed))

    def _integer(self, index: int, sub: int) -> ObjectInfo:
        info = self.object_info(index, sub)
        if info.type_min is None:
            raise ProtocolError(f"node {self.node_id}: 0x{index:04X}:{sub:02X} ({info.name}) is not an integer "
                                f"object (data type 0x{info.data_type:04X}); use upload/download for its bytes")
        return info

    # --- raw integers, for objects outside the dictionary --------------------------------------
    def read_uint(self, index: int, sub: int = 0) -> int:
        """Upload and interpret all bytes received as an unsigned little-endian integer."""
        return int.from_bytes(self.upload(index, sub), "little", signed=False)

    def read_int(self, index: int, sub: int = 0) -> int:
        """Upload and interpret all bytes received as a signed little-endian integer."""
        return int.from_bytes(self.upload(index, sub), "little", signed=True)

    # --- transfers --------------------------------------------------------------------------
    def upload(self, index: int, sub: int = 0) -> bytes:
        """Read an object; expedited or segmented, as the server chooses."""
        self._drain()
        answer = self._request(codec.sdo_upload_request(self.node_id, index, sub), index, sub)
        return self._upload_from(answer, index, sub)

    def _upload_from(self, answer: SdoMessage, index: int, sub: int) -> bytes:
        """The rest of an upload after the server's initiate response ``answer``."""
        if answer.kind != SdoKind.UPLOAD_INITIATE_RESPONSE or (answer.index, answer.sub) != (index, sub):
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"unexpected answer {answer.kind.name}")
        if answer.expedited:
            return answer.data
        data = bytearray()
        toggle = 0
        while True:
            seg = self._request(codec.sdo_upload_segment_request(self.node_id, toggle), index, sub)
            if seg.kind != SdoKind.UPLOAD_SEGMENT_RESPONSE:
                self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"unexpected answer {seg.kind.name}")
            if seg.toggle != toggle:
                self._fail(index, sub, SdoAbort.TOGGLE_BIT, f"segment toggle {seg.toggle}, expected {toggle}")
            data += seg.data
            if seg.last:
                break
            toggle ^= 1
        if answer.size is not None and answer.size != len(data):
            self._fail(index, sub, SdoAbort.LENGTH_MISMATCH, f"{len(data)} bytes received, {answer.size} indicated")
        return bytes(data)

    def download(self, index: int, sub: int, data: bytes) -> None:
        """Write an object: expedited for 1..4 bytes, segmented (size indicated) otherwise."""
        self._drain()
        data = bytes(data)
        expedited = 1 <= len(data) <= 4
        if expedited:
            first = codec.sdo_download_expedited(self.node_id, index, sub, data)
        else:
            first = codec.sdo_download_initiate_segmented(self.node_id, index, sub, len(data))
        answer = self._request(first, index, sub)
        if answer.kind != SdoKind.DOWNLOAD_INITIATE_RESPONSE or (answer.index, answer.sub) != (index, sub):
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"unexpected answer {answer.kind.name}")
        if expedited:
            return
        for toggle, chunk, last in codec.split_segments(data):
            ack = self._request(codec.sdo_segment(self.node_id, toggle, chunk, last, from_server=False), index, sub)
            if ack.kind != SdoKind.DOWNLOAD_SEGMENT_RESPONSE:
                self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"unexpected answer {ack.kind.name}")
            if ack.toggle != toggle:
                self._fail(index, sub, SdoAbort.TOGGLE_BIT, f"ack toggle {ack.toggle}, expected {toggle}")

    # --- block transfer (CiA 301 §7.2.4.3.9..16) ----------------------------------------------
    def _block(self, msg: SdoMessage, want: BlockKind, index: int, sub: int) -> BlockMessage:
        """The block frame ``msg`` as ``want``; anything else aborts (0x05040001)."""
        if msg.kind is not SdoKind.BLOCK:
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"{msg.kind.name} where a block frame was due")
        try:
            m = sdo_block.decode_block(Frame(FunctionCode.SDO_TX + self.node_id, msg.data))
        except ProtocolError as exc:
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, str(exc))
        if m.kind is not want:
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"{m.kind.name} where {want.name} was due")
        if want in (BlockKind.UPLOAD_INITIATE_RESPONSE, BlockKind.DOWNLOAD_INITIATE_RESPONSE) \
                and (m.index, m.sub) != (index, sub):
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"answer for 0x{m.index:04X}:{m.sub:02X}")
        return m

    def block_upload(self, index: int, sub: int = 0, *, crc: bool = True,
                     block_size: int = sdo_block.MAX_BLOCK_SIZE) -> bytes:
        """Read an object by block upload (CRC checked when both sides support it); a server that
        answers with a normal upload initiate response is followed in that protocol.

        A segment out of order ends the sub-block early: the confirmation names the last one
        received in order and the server repeats from there.
        """
        self._drain()
        n = self.node_id
        first = self._request(sdo_block.upload_initiate(n, index, sub, block_size, crc=crc), index, sub)
        if first.kind is SdoKind.UPLOAD_INITIATE_RESPONSE:
            # the server switched to a normal upload (CiA 301 lets it below the client's threshold;
            # canopen's server does it always): go on with that protocol
            return self._upload_from(first, index, sub)
        init = self._block(first, BlockKind.UPLOAD_INITIATE_RESPONSE, index, sub)
        use_crc = crc and init.crc_supported
        self.network.send(sdo_block.upload_start(n))
        data, ackseq = bytearray(), 0
        while True:
            raw = self._receive_raw(index, sub)
            if raw.data[:1] == b"\x80":  # sequence number 0 with c set: the server's abort
                code = int.from_bytes(raw.data[4:8], "little")
                raise SdoAbortError(n, index, sub, code, describe(code))
            try:
                seqno, last, chunk = sdo_block.decode_segment(raw)
            except ProtocolError as exc:
                self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, str(exc))
            if seqno == 0 or seqno > block_size:
                self._fail(index, sub, SdoAbort.SEQUENCE_NUMBER, f"segment {seqno} of a block of {block_size}")
            in_order = seqno == ackseq + 1
            if in_order:
                data += chunk
                ackseq = seqno
            if seqno == block_size or last:
                self.network.send(sdo_block.ack(n, ackseq, block_size, from_server=False))
                if last and in_order:
                    break
                ackseq = 0
        end = self._block(self._receive(index, sub), BlockKind.UPLOAD_END, index, sub)
        out = bytes(data[: len(data) - end.unused])
        if init.size is not None and init.size != len(out):
            self._fail(index, sub, SdoAbort.LENGTH_MISMATCH, f"{len(out)} bytes received, {init.size} indicated")
        if use_crc and sdo_block.crc16(out) != end.crc:
            self._fail(index, sub, SdoAbort.CRC, f"CRC 0x{end.crc:04X} sent, 0x{sdo_block.crc16(out):04X} computed")
        self.network.send(sdo_block.upload_end_response(n))
        return out

    def block_download(self, index: int, sub: int, data: bytes, *, crc: bool = True) -> None:
        """Write an object by block download (size indicated; CRC when the server supports it)."""
        self._drain()
        n, data = self.node_id, bytes(data)
        first = self._request(sdo_block.download_initiate(n, index, sub, len(data), crc=crc), index, sub)
        init = self._block(first, BlockKind.DOWNLOAD_INITIATE_RESPONSE, index, sub)
        use_crc, block_size = crc and init.crc_supported, init.block_size
        if not 1 <= block_size <= sdo_block.MAX_BLOCK_SIZE:
            self._fail(index, sub, SdoAbort.BLOCK_SIZE, f"server block size {block_size}")
        chunks = sdo_block.split(data)
        pos = 0
        while pos < len(chunks):
            block = chunks[pos : pos + block_size]
            for k, chunk in enumerate(block):
                last = pos + k == len(chunks) - 1
                self.network.send(sdo_block.segment(n, k + 1, chunk, last, from_server=False))
            ack = self._block(self._receive(index, sub), BlockKind.ACK, index, sub)
            if ack.ackseq > len(block):
                self._fail(index, sub, SdoAbort.SEQUENCE_NUMBER, f"ackseq {ack.ackseq} of {len(block)} sent")
            if not 1 <= ack.block_size <= sdo_block.MAX_BLOCK_SIZE:
                self._fail(index, sub, SdoAbort.BLOCK_SIZE, f"server block size {ack.block_size}")
            pos += ack.ackseq
            block_size = ack.block_size
        crc_value = sdo_block.crc16(data) if use_crc else 0
        end = self._request(sdo_block.download_end(n, 7 - len(chunks[-1]), crc_value), index, sub)
        self._block(end, BlockKind.DOWNLOAD_END_RESPONSE, index, sub)

    # --- conversation -----------------------------------------------------------------------
    def _drain(self) -> None:
        # a late answer of an earlier, timed-out transfer must not be taken for this one's
        while True:
            try:
                self._rx.get_nowait()
            except queue.Empty:
                return

    def _request(self, frame: Frame, index: int, sub: int) -> SdoMessage:
        self.network.send(frame)
        return self._receive(index, sub)

    def _receive_raw(self, index: int, sub: int, deadline: float | None = None,
                     stray: SdoMessage | None = None) -> Frame:
        """The next frame of the server, undecoded, by ``deadline`` (monotonic s; None: the
        timeout from now); none in time aborts (0x05040000) and raises, saying what ``stray``
        answer came instead."""
        try:
            return self._answer(deadline)
        except queue.Empty:
            self._send_abort(index, sub, SdoAbort.TIMEOUT)
            instead = (f"; an answer for 0x{stray.index:04X}:{stray.sub:02X} came instead, taken for the late "
                       f"answer of an earlier transfer" if stray is not None else "")
            raise SdoTimeoutError(
                self.node_id, index, sub, SdoAbort.TIMEOUT,
                f"no answer within {self.timeout_s * 1e3:.0f} ms, transfer aborted{instead}",
            ) from None

    def _receive(self, index: int, sub: int) -> SdoMessage:
        """The next answer of the server for this object, decoded; a server abort raises
        ``SdoAbortError``.

        An initiate response or abort that names another object is the late answer of an
        earlier transfer that timed out here (a slow server answers after our abort; CiA 301
        has no transfer id): it is dropped (``late_answers``) and the wait goes on to the same
        deadline, so that it is neither taken for this transfer's failure nor its abort code
        for this object's.
        """
        deadline = time.monotonic() + self.timeout_s
        stray: SdoMessage | None = None
        while True:
            raw = self._receive_raw(index, sub, deadline, stray)
            try:
                msg = codec.decode_sdo(raw)
            except ProtocolError as exc:
                self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"undecodable answer {raw}: {exc}")
            if msg.kind in _NAMED_ANSWERS and (msg.index, msg.sub) != (index, sub):
                self.late_answers += 1
                stray = msg
                continue
            if msg.kind == SdoKind.ABORT:
                raise SdoAbortError(self.node_id, index, sub, msg.abort_code, describe(msg.abort_code))
            return msg

    def _answer(self, deadline: float | None = None) -> Frame:
        # raises queue.Empty on timeout, BusError as soon as the bus fails
        network = self.network
        if deadline is None:
            deadline = time.monotonic() + self.timeout_s
        if not network.paused:
            while True:
                network.raise_if_bus_error()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise queue.Empty
                frame = self._rx.get(timeout=left)
                if frame is not None:
                    return frame
        # the network's thread is paused (cyclic phase): receive on this thread (poll raises BusError)
        while True:
            while not self._rx.empty():
                if (frame := self._rx.get_nowait()) is not None:
                    return frame
            left = deadline - time.monotonic()
            if left <= 0:
                raise queue.Empty
            network.poll(left)

    def _send_abort(self, index: int, sub: int, code: int) -> None:
        try:
            self.network.send(codec.sdo_abort(self.node_id, index, sub, code, from_server=False))
        except HilbridgeError:
            pass  # the network is gone; the error raised by the caller says enough

    def _fail(self, index: int, sub: int, code: SdoAbort, why: str) -> None:
        self._send_abort(index, sub, code)
        raise SdoAbortError(self.node_id, index, sub, code, f"{describe(code)}: {why}; aborted by the master")
