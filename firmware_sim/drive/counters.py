"""What happened on one emulated drive, counted for the host's report and for tests.

One ``NodeCounters`` per node, handed to each part of the node at construction; each part
counts only its own events into it (the fields say which part), so the host reads one record.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class NodeCounters:
    """Event counts of one node; the comment after each field names the part that counts it."""

    syncs: int = 0  # DriveNode: SYNC frames handled
    tpdos_sent: int = 0  # PdoEngine
    rpdos_received: int = 0  # PdoEngine: RPDOs long enough for their mapping
    rpdo_length_errors: int = 0  # PdoEngine: RPDOs shorter than their mapping (EMCY 0x8210)
    rpdo_timeouts: int = 0  # PdoEngine: more SYNCs without an RPDO than 0x2010 allows
    rpdos_outside_window: int = 0  # PdoEngine: synchronous RPDOs after the SYNC window 0x1007
    sync_losses: int = 0  # PdoEngine: no SYNC for 0x2010 periods of 0x1006
    heartbeat_timeouts: int = 0  # NmtSlave: the consumed heartbeat (0x1016) lost
    sdo_requests: int = 0  # DriveNode: frames on the SDO request COB-ID
    sdo_aborts: int = 0  # DriveNode, from SdoServer.aborts_sent
    emcy_sent: int = 0  # EmcyProducer
    malformed: int = 0  # DriveNode: frames the node could not decode
    saturated: int = 0  # store_sample: sensor values clamped to their object's range
    torque_clamped: int = 0  # Cia402Axis: SYNC periods whose torque 0x6072 (max torque) limited
    sensor_faults: int = 0  # DriveNode: implausible link encoder samples (0x2040, 0x2041)
