"""Per-cycle timing of the cyclic exchange, in arrays allocated before the first SYNC.

One row per cycle: how late the SYNC left after its tick (realtime), how long after the SYNC the
last TPDO of the cycle came (NaN where one was missing) and the RPDOs left, and the CPU time of the master's own
work in the cycle (``time.thread_time`` around the SYNC, the collection and decode, and around
the RPDO encode and send; the wait for the tick and the controller are not in it), sampled on
every eighth cycle. Writing a row
is a few float stores: nothing is allocated in the cyclic phase, and a run longer than the
capacity stops recording (``dropped`` counts the cycles not kept) instead of growing a list.
"""

from __future__ import annotations

import math

import numpy as np


def percentiles_us(values: np.ndarray) -> dict[str, float | None]:
    """p50/p99/max in µs of the finite values (s); None each where none is finite."""
    good = values[np.isfinite(values)] * 1e6
    if not len(good):
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(good, 50)), "p99": float(np.percentile(good, 99)), "max": float(good.max())}


class CycleTiming:
    """Preallocated timing rows of up to ``capacity`` cycles (s).

    Attributes:
        sync_late_s: SYNC sent after its tick (NaN in lockstep: there is no tick).
        woke_late_s: the wait for the tick ended after it (the previous cycle overran the
            period, or the thread got the CPU late); ``sync_late_s - woke_late_s`` is the SYNC's
            own path (the send, and the few checks before it). NaN in lockstep.
        tpdo_after_sync_s: the last TPDO of the cycle after its SYNC (NaN: incomplete cycle).
        rpdo_after_sync_s: the cycle's RPDOs sent after its SYNC (the path through the controller:
            past the period, the next SYNC is late).
        cpu_s: CPU time of the master's work in the cycle, on every ``CPU_EVERY``-th cycle
            (``hilbridge.master.cycle``; NaN in the others: reading a thread's CPU clock is a
            system call, and four a cycle cost more than the work they measure). In real time
            the clock is read right after the SYNC (not on its path) and the SYNC's path is
            counted by its wall time: it has no wait in it.
        n: rows written.
        dropped: cycles past the capacity (not kept).
    """

    __slots__ = ("sync_late_s", "woke_late_s", "tpdo_after_sync_s", "rpdo_after_sync_s", "cpu_s", "n", "dropped", "capacity")

    def __init__(self, capacity: int):
        self.capacity = max(int(capacity), 0)
        # full(), not empty(): every page is touched now, not at the first store of the cyclic phase
        self.sync_late_s = np.full(self.capacity, math.nan)
        self.woke_late_s = np.full(self.capacity, math.nan)
        self.tpdo_after_sync_s = np.full(self.capacity, math.nan)
        self.rpdo_after_sync_s = np.full(self.capacity, math.nan)
        self.cpu_s = np.full(self.capacity, math.nan)
        self.n = 0
        self.dropped = 0

    def summary(self) -> dict:
        """p50/p99/max in µs of each row kind over the rows written (None where none is finite)."""
        n = self.n
        return {"cycles_timed": n, "cycles_not_timed": self.dropped,
                "sync_late_us": percentiles_us(self.sync_late_s[:n]),
                "woke_late_us": percentiles_us(self.woke_late_s[:n]),
                "sync_path_us": percentiles_us(self.sync_late_s[:n] - self.woke_late_s[:n]),
                "tpdo_after_sync_us": percentiles_us(self.tpdo_after_sync_s[:n]),
                "rpdo_after_sync_us": percentiles_us(self.rpdo_after_sync_s[:n]),
                "master_cpu_us": percentiles_us(self.cpu_s[:n])}


__all__ = ["CycleTiming", "percentiles_us"]
