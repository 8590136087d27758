"""SDO client (CiA 301 §7.2.4): expedited and segmented upload/download with a timeout per frame.

All frames are built and parsed by :mod:`hilbridge.protocol.codec`; this module only does the
conversation: send a request, wait for the answer of the server on 0x580 + node, check it,
continue. A server abort raises :class:`SdoAbortError` with the server's code; a wrong answer
(other object, wrong toggle, wrong size) aborts the transfer locally and raises the same error
with the code the client sent; no answer in time sends abort 0x05040000 and raises
:class:`SdoTimeoutError`. Every error names the node and the object.
"""

from __future__ import annotations

import queue
import time

from hilbridge.errors import HilbridgeError, ProtocolError, SdoAbortError, SdoTimeoutError
from hilbridge.protocol import codec
from hilbridge.protocol.codec import SdoKind, SdoMessage
from hilbridge.protocol.constants import FunctionCode, SdoAbort, describe
from hilbridge.protocol.frames import Frame

from .network import Network


class SdoClient:
    """The SDO client of the master for one server node.

    Args:
        network: the started network.
        node_id: the server's node id (1..127).
        timeout_s: how long to wait for each answer of the server (s).
    """

    #: default response timeout (s); CiA 301 leaves it to the application, drives answer in < 10 ms
    TIMEOUT_S = 0.5

    def __init__(self, network: Network, node_id: int, *, timeout_s: float | None = None):
        self.network = network
        self.node_id = node_id
        self.timeout_s = self.TIMEOUT_S if timeout_s is None else timeout_s
        self._rx: queue.Queue[Frame] = queue.Queue()
        self._cob_rx = FunctionCode.SDO_TX + node_id  # server -> client
        network.subscribe(self._cob_rx, self._on_frame)

    def close(self) -> None:
        self.network.unsubscribe(self._cob_rx, self._on_frame)

    def _on_frame(self, frame: Frame, _stamp: float) -> None:
        self._rx.put(frame)

    # --- typed helpers ----------------------------------------------------------------------
    def read_uint(self, index: int, sub: int = 0) -> int:
        """Upload and interpret the bytes as an unsigned little-endian integer."""
        return int.from_bytes(self.upload(index, sub), "little", signed=False)

    def read_int(self, index: int, sub: int = 0) -> int:
        """Upload and interpret the bytes as a signed little-endian integer."""
        return int.from_bytes(self.upload(index, sub), "little", signed=True)

    def write_uint(self, index: int, sub: int, value: int, size: int) -> None:
        """Download ``value`` as an unsigned integer of ``size`` bytes."""
        self.download(index, sub, int(value).to_bytes(size, "little", signed=False))

    def write_int(self, index: int, sub: int, value: int, size: int) -> None:
        """Download ``value`` as a signed integer of ``size`` bytes."""
        self.download(index, sub, int(value).to_bytes(size, "little", signed=True))

    # --- transfers --------------------------------------------------------------------------
    def upload(self, index: int, sub: int = 0) -> bytes:
        """Read an object; expedited or segmented, as the server chooses."""
        self._drain()
        answer = self._request(codec.sdo_upload_request(self.node_id, index, sub), index, sub)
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
        try:
            raw = self._answer()
        except queue.Empty:
            self._send_abort(index, sub, SdoAbort.TIMEOUT)
            raise SdoTimeoutError(
                self.node_id, index, sub, SdoAbort.TIMEOUT,
                f"no answer within {self.timeout_s * 1e3:.0f} ms, transfer aborted",
            ) from None
        try:
            msg = codec.decode_sdo(raw)
        except ProtocolError as exc:
            self._fail(index, sub, SdoAbort.COMMAND_SPECIFIER, f"undecodable answer {raw}: {exc}")
        if msg.kind == SdoKind.ABORT:
            raise SdoAbortError(self.node_id, index, sub, msg.abort_code, describe(msg.abort_code))
        return msg

    def _answer(self) -> Frame:
        if not self.network.paused:
            return self._rx.get(timeout=self.timeout_s)
        # the network's thread is paused (cyclic phase): receive on this thread
        deadline = time.monotonic() + self.timeout_s
        while self._rx.empty():
            left = deadline - time.monotonic()
            if left <= 0:
                raise queue.Empty
            self.network.poll(left)
        return self._rx.get_nowait()

    def _send_abort(self, index: int, sub: int, code: int) -> None:
        try:
            self.network.send(codec.sdo_abort(self.node_id, index, sub, code, from_server=False))
        except HilbridgeError:
            pass  # the network is gone; the error raised by the caller says enough

    def _fail(self, index: int, sub: int, code: SdoAbort, why: str) -> None:
        self._send_abort(index, sub, code)
        raise SdoAbortError(self.node_id, index, sub, code, f"{describe(code)}: {why}; aborted by the master")
