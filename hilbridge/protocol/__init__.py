"""The pure CANopen protocol layer of hilbridge (CiA 301 services, CiA 402 state machine).

Modules: ``constants`` (IntEnums and object indices), ``frames`` (``Frame`` and the python-can
edge), ``codec`` (NMT, SYNC, heartbeat, EMCY, SDO), ``pdo`` (mappings and the default layout),
``scaling`` (SI <-> raw), ``cia402`` (drive state machine), ``busload`` (bus-load budget),
``od`` (the EDS as immutable records). Nothing here performs I/O.
"""

from hilbridge.protocol.constants import (
    Cia402State,
    EmcyCode,
    FunctionCode,
    NmtCommand,
    NmtState,
    OperationMode,
    SdoAbort,
    describe,
)
from hilbridge.protocol.frames import Frame, from_message, to_message

__all__ = [
    "Cia402State", "EmcyCode", "Frame", "FunctionCode", "NmtCommand", "NmtState",
    "OperationMode", "SdoAbort", "describe", "from_message", "to_message",
]
