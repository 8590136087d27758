"""The CAN frame as the protocol layer sees it, and the only contact with python-can.

A ``Frame`` is an 11-bit classic CAN data frame: COB-ID and 0..8 data bytes. Remote frames,
error frames and 29-bit frames are not part of this protocol; ``from_message`` rejects them
with ``ProtocolError`` so that the caller can count and log them as foreign.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from hilbridge.errors import ProtocolError
from hilbridge.fastinit import fast_init

if TYPE_CHECKING:  # python-can is imported lazily: the pure layer must not need it
    import can


@fast_init
@dataclass(frozen=True, slots=True)
class Frame:
    """One classic CAN data frame with an 11-bit identifier.

    Attributes:
        cob_id: 11-bit CAN identifier (0x000..0x7FF).
        data: payload, 0..8 bytes.
    """

    cob_id: int
    data: bytes = b""

    def __post_init__(self) -> None:
        if not 0 <= self.cob_id <= 0x7FF:
            raise ProtocolError(f"COB-ID 0x{self.cob_id:X} is not an 11-bit identifier")
        if len(self.data) > 8:
            raise ProtocolError(f"frame 0x{self.cob_id:03X}: {len(self.data)} data bytes, classic CAN allows 8")
        if not isinstance(self.data, bytes):
            # frozen: bypass __setattr__ so bytearray/memoryview callers get an immutable copy
            object.__setattr__(self, "data", bytes(self.data))

    def __str__(self) -> str:
        return f"{self.cob_id:03X}#{self.data.hex().upper()}"


def to_message(frame: Frame, *, timestamp: float = 0.0) -> "can.Message":
    """The python-can message for a frame (11-bit data frame)."""
    import can

    return can.Message(
        arbitration_id=frame.cob_id,
        data=frame.data,
        is_extended_id=False,
        timestamp=timestamp,
    )


def from_message(msg: "can.Message") -> Frame:
    """The frame of a python-can message; raises ``ProtocolError`` for frames this protocol lacks."""
    if msg.is_error_frame:
        raise ProtocolError("error frame")
    if msg.is_remote_frame:
        raise ProtocolError(f"remote frame 0x{msg.arbitration_id:X}: RTR is not used")
    if msg.is_extended_id:
        raise ProtocolError(f"29-bit identifier 0x{msg.arbitration_id:08X}: only 11-bit COB-IDs are used")
    if getattr(msg, "is_fd", False) and len(msg.data) > 8:
        raise ProtocolError(f"CAN FD frame 0x{msg.arbitration_id:03X} with {len(msg.data)} bytes")
    return Frame(msg.arbitration_id, bytes(msg.data))
