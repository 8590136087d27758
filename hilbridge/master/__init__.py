"""The CANopen master (CiA 301/402) on python-can: bring-up, cyclic exchange, shutdown, recording.

Modules: ``network`` (notifier, routing by COB-ID, recording), ``sdo_client``, ``nmt``, ``emcy``,
``bringup``, ``layout`` (pure PDO en/decoding of a cycle), ``cycle``, ``master`` (the context
manager that ties them), ``recording`` and ``replay``.
"""

from .bringup import BringUpConfig, BringUpReport
from .cycle import ClockMode, CycleSample, CyclicExchange
from .layout import CycleLayout, make_layout
from .master import Master, MasterConfig, ShutdownReport
from .network import Network
from .replay import ReplayedCycle, ReplayedRun, replay
from .sdo_client import SdoClient

__all__ = [
    "BringUpConfig", "BringUpReport", "ClockMode", "CycleLayout", "CycleSample", "CyclicExchange",
    "Master", "MasterConfig", "Network", "ReplayedCycle", "ReplayedRun", "SdoClient", "ShutdownReport",
    "make_layout", "replay",
]
