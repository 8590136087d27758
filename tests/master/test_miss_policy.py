"""The miss policy in cycles and in time, skipped ticks, the timing rows and the floor, on an
injected clock: no wall time is measured, every figure is exact.

The drives are a fake bus that answers each SYNC at once with the TPDOs of its joints, except
the joints told to be silent; waiting on it (a receive that times out) moves the fake clock on
by the timeout, and every read of the clock moves it on by 1 µs (so a spin to a tick ends).
"""

from __future__ import annotations

import collections
import math

import can
import numpy as np
import pytest

from hilbridge.errors import BusTimeoutError
from hilbridge.master.cycle import CPU_EVERY, ClockMode, CyclicExchange
from hilbridge.master.layout import make_layout
from hilbridge.master.network import Network
from hilbridge.rt import measure_floor, wait_until

PERIOD_S = 0.001
NODES = (1, 2)


class FakeClock:
    def __init__(self, step_s: float = 1e-6):
        self.now = 100.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.now += self.step_s
        return self.now

    def advance(self, dt: float) -> None:
        self.now += max(dt, 0.0)


class FakeDrives(can.BusABC):
    """Answers SYNC with the TPDOs of the joints not in ``silent``; a stall delays everything."""

    def __init__(self, clock: FakeClock, layout):
        super().__init__(channel="fake")
        self.channel_info = "fake drives"
        self.clock = clock
        self.silent: set[int] = set()
        self.syncs: list[float] = []
        self._queue: collections.deque[can.Message] = collections.deque()
        self._tpdos = []
        for plan in layout.tpdos:
            values = [0x27 if name == "statusword" else 0.5 for name in plan.codec.names]
            data, _ = plan.codec.encode(values)
            self._tpdos.append((layout.node_ids[plan.joint],
                                can.Message(arbitration_id=plan.cob_id, data=data, is_extended_id=False)))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == 0x080:
            self.syncs.append(self.clock.now)
            self._queue.extend(m for node, m in self._tpdos if node not in self.silent)

    def _recv_internal(self, timeout):  # pragma: no cover - recv is overridden
        return None, True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._queue:
            return self._queue.popleft()
        self.clock.advance(timeout or 0.0)  # waited the whole timeout: nothing came
        return None


@pytest.fixture
def rig():
    clock = FakeClock()
    layout = make_layout(NODES)
    bus = FakeDrives(clock, layout)
    net = Network(bus)
    net.pause_thread()  # polling mode, as the master's cyclic phase

    def make(mode=ClockMode.REALTIME, **kwargs):
        kwargs.setdefault("max_consecutive_misses", 3)
        return CyclicExchange(net, layout, period_s=PERIOD_S, mode=mode, clock=clock, **kwargs)

    yield clock, bus, make
    net.close()
    bus.shutdown()


def test_realtime_holds_within_max_stale_s_then_stops(rig):
    clock, bus, make = rig
    cycle = make(max_stale_s=0.010)
    assert cycle.sync_and_collect().complete
    bus.silent = {2}
    held = 0
    with pytest.raises(BusTimeoutError, match=r"nodes \[2\].*10\.0 ms without a fresh sample.*max_stale_s 10 ms"):
        for _ in range(30):
            s = cycle.sync_and_collect()
            assert s.stale_nodes == (2,) and not s.complete
            assert np.isnan(s.measurements.link_position_rad[1]) and not np.isnan(s.measurements.link_position_rad[0])
            cycle.raise_if_missing(s)  # raises once 10 ms have passed without a fresh sample of node 2
            held += 1
    # 3 consecutive misses came after 3 ms: the time decided, at the tick 10 ms after the last fresh SYNC
    assert held == 9
    assert cycle.counters.consecutive_misses == {1: 0, 2: 10}
    assert cycle.counters.longest_stale_s == pytest.approx(0.010, abs=2e-5)
    assert cycle.counters.stale_cycles == 10 and cycle.counters.missing_tpdos == 20


def test_realtime_a_hiccup_shorter_than_max_stale_s_does_not_stop(rig):
    clock, bus, make = rig
    cycle = make(max_stale_s=0.050)
    cycle.sync_and_collect()
    bus.silent = {1, 2}
    for _ in range(5):  # a 5 ms hiccup of the drives: 5 stale cycles, past max_consecutive_misses
        cycle.raise_if_missing(cycle.sync_and_collect())
    bus.silent = set()
    s = cycle.sync_and_collect()
    cycle.raise_if_missing(s)
    assert s.complete and cycle.counters.consecutive_misses == {1: 0, 2: 0}
    assert cycle.counters.stale_cycles == 5
    assert cycle.counters.longest_stale_s == pytest.approx(0.005, abs=2e-5)


def test_lockstep_stops_after_max_consecutive_misses_whatever_the_time(rig):
    clock, bus, make = rig
    cycle = make(ClockMode.LOCKSTEP, deadline_s=0.0001, max_stale_s=10.0)
    cycle.sync_and_collect()
    bus.silent = {1}
    cycle.raise_if_missing(cycle.sync_and_collect())
    cycle.raise_if_missing(cycle.sync_and_collect())
    with pytest.raises(BusTimeoutError, match=r"nodes \[1\]: TPDOs missing in 3 consecutive cycles \(last at cycle 3"):
        cycle.raise_if_missing(cycle.sync_and_collect())


def test_realtime_needs_the_cycles_too(rig):
    # a long period: 2 misses span 0.2 s > max_stale_s, but max_consecutive_misses is 3
    clock, bus, make = rig
    cycle = CyclicExchange(make().network, make().layout, period_s=0.1, mode=ClockMode.REALTIME, clock=clock,
                           max_consecutive_misses=3, max_stale_s=0.05)
    cycle.sync_and_collect()
    bus.silent = {2}
    cycle.raise_if_missing(cycle.sync_and_collect())
    cycle.raise_if_missing(cycle.sync_and_collect())
    with pytest.raises(BusTimeoutError):
        cycle.raise_if_missing(cycle.sync_and_collect())


def test_sync_on_the_tick_and_a_stall_skips_whole_ticks(rig):
    clock, bus, make = rig
    cycle = make(max_stale_s=0.05)
    for _ in range(5):
        assert cycle.sync_and_collect().ticks_skipped == 0
    ticks = np.diff(bus.syncs)
    assert ticks == pytest.approx(PERIOD_S, abs=3e-6)  # on the tick (to the clock's 1 us reads)
    clock.advance(3.3 * PERIOD_S)  # the master stalls for 3.3 periods after its 5th SYNC
    s = cycle.sync_and_collect()
    assert s.ticks_skipped == 2  # ticks 5 and 6 are gone; tick 7 goes out 0.3 ms late, not a burst of three
    assert cycle.counters.skipped_ticks == 2 and cycle.counters.late_syncs == 0
    assert bus.syncs[-1] - bus.syncs[-2] == pytest.approx(3.3 * PERIOD_S, abs=1e-5)
    assert cycle.sync_and_collect().ticks_skipped == 0  # and back on the schedule
    assert bus.syncs[-1] - bus.syncs[-3] == pytest.approx(4.0 * PERIOD_S, abs=1e-5)


def test_late_sync_counted(rig):
    clock, bus, make = rig
    cycle = make(max_stale_s=0.05)
    assert not cycle.sync_and_collect().late
    assert not cycle.sync_and_collect().late
    clock.advance(1.6 * PERIOD_S)  # into the next tick's second half, not a whole tick past it
    s = cycle.sync_and_collect()
    assert cycle.counters.late_syncs == 1 and cycle.counters.skipped_ticks == 0
    assert s.late and s.complete  # every TPDO is in, but not of this tick's instant
    clock.advance(0.8 * PERIOD_S)  # the next tick is 0.4 ms off: late, but on its own half
    assert not cycle.sync_and_collect().late


def test_late_samples_count_toward_the_miss_policy_in_cycles_and_in_time(rig):
    """Late SYNCs, one after the other (the master stalling again and again): each sample is set
    aside by the controller like a stale one, so the policy counts it for every joint and stops
    the run at max_stale_s, as it would for missing TPDOs; an on-time sample ends the run."""
    clock, bus, make = rig
    cycle = make(max_stale_s=0.005)
    cycle.raise_if_missing(cycle.sync_and_collect())
    for i in range(2):  # two late cycles (0.6, then 0.6 again: a whole period after the last)
        clock.advance((1.6 if i == 0 else 1.0) * PERIOD_S)
        s = cycle.sync_and_collect()
        assert s.late and s.complete
        cycle.raise_if_missing(s)
    assert cycle.counters.consecutive_misses == {1: 2, 2: 2}
    s = cycle.sync_and_collect()  # on time again: the run of misses ends
    assert not s.late
    cycle.raise_if_missing(s)
    assert cycle.counters.consecutive_misses == {1: 0, 2: 0}
    with pytest.raises(BusTimeoutError, match=r"nodes \[1, 2\]: samples set aside \(SYNCs late or TPDOs missing\)"
                                              r" in 3 consecutive cycles and \d+\.\d ms without a fresh sample"):
        for i in range(10):
            clock.advance((1.6 if i == 0 else 1.0) * PERIOD_S)
            cycle.raise_if_missing(cycle.sync_and_collect())
    # the SYNCs 1.6, 2.6, ... ms after the last fresh one: the 5th is past 5 ms (3 cycles came first)
    assert cycle.counters.late_cycles == 2 + 5 and cycle.counters.stale_cycles == 0
    assert cycle.counters.consecutive_misses == {1: 5, 2: 5}
    assert cycle.counters.longest_stale_s == pytest.approx(0.0056, abs=5e-5)


def test_timing_rows_preallocated_and_bounded(rig):
    clock, bus, make = rig
    cycle = make(max_stale_s=0.05)
    timing = cycle.start_timing(4)
    arrays = (timing.sync_late_s, timing.tpdo_after_sync_s, timing.cpu_s)
    for k in range(6):
        if k == 2:
            bus.silent = {1}
        s = cycle.sync_and_collect()
        cycle.send_commands(np.zeros(2))
        bus.silent = set()
        assert s.cycle == k
    assert (timing.sync_late_s, timing.tpdo_after_sync_s, timing.cpu_s) == arrays  # the same arrays, not grown
    assert timing.n == 4 and timing.dropped == 2
    assert np.isfinite(timing.sync_late_s).all() and (timing.sync_late_s >= 0).all()
    assert math.isnan(timing.tpdo_after_sync_s[2])  # the incomplete cycle has no arrival time
    assert np.isfinite(timing.tpdo_after_sync_s[[0, 1, 3]]).all()
    # the CPU time on every CPU_EVERY-th cycle (the first is one), NaN in the others
    assert [math.isfinite(c) for c in timing.cpu_s] == [k % CPU_EVERY == 0 for k in range(4)]
    assert timing.cpu_s[0] >= 0 and np.isfinite(timing.rpdo_after_sync_s).all()
    summary = timing.summary()
    assert summary["cycles_timed"] == 4 and summary["cycles_not_timed"] == 2
    assert summary["sync_late_us"]["max"] < 10  # within a few reads of the fake clock


def test_realtime_frames_before_the_tick_are_handled_in_the_wait_not_taken_for_the_next_cycle(rig):
    """The TPDOs of a SYNC that come after its deadline, before the next tick, are received in the
    wait for that tick (window closed: counted late, recorded, never taken for the next cycle's)."""
    clock, bus, make = rig
    cycle = make(max_stale_s=0.05)
    cycle.sync_and_collect()
    bus.silent = {1}
    assert not cycle.sync_and_collect().complete
    bus.silent = set()
    late = [m for node, m in bus._tpdos if node == 1]
    bus._queue.extend(late)  # node 1's answers to that SYNC, past its deadline
    before = cycle.counters.late_tpdos
    s = cycle.sync_and_collect()
    assert cycle.counters.late_tpdos == before + len(late)
    assert s.complete and not bus._queue  # this cycle's own TPDOs, each taken once


def test_lateness_split_into_waking_late_and_the_syncs_own_path(rig):
    """A cycle that overran the period wakes late for the next tick (woke_late); what the master
    does after waking until the SYNC is out is the SYNC's own path (sync_late - woke_late)."""
    clock, bus, make = rig
    cycle = make(max_stale_s=0.05)
    timing = cycle.start_timing(8)
    cycle.sync_and_collect()
    cycle.send_commands(np.zeros(2))
    clock.advance(1.3 * PERIOD_S)  # the controller took 1.3 periods: the next tick is 0.3 ms past
    cycle.sync_and_collect()
    cycle.send_commands(np.zeros(2))
    assert timing.woke_late_s[0] < 5e-6
    assert timing.woke_late_s[1] == pytest.approx(0.3 * PERIOD_S, abs=1e-5)
    path = timing.sync_late_s[:2] - timing.woke_late_s[:2]
    assert (path >= 0).all() and (path < 10e-6).all()  # a few reads of the fake clock
    summary = timing.summary()
    assert summary["woke_late_us"]["max"] == pytest.approx(300, abs=10)
    assert summary["sync_path_us"]["max"] < 10


def test_floor_counts_late_ticks_on_a_fake_clock():
    clock = FakeClock(step_s=1e-6)
    stalls = {10: 0.0028}  # the sleep before tick 9 takes 2.8 ms longer (its 0.2 ms of spin absorb part)

    def sleep(dt: float) -> None:
        k = round((clock.now - t_start) / PERIOD_S)
        clock.advance(dt + stalls.pop(k, 0.0))

    t_start = clock.now
    floor = measure_floor(PERIOD_S, 0.05, spin_s=0.0002, clock=clock, sleep=sleep)
    assert floor.ticks == 50
    # the stall makes the woken tick 2.6 ms late, the next two 1.6 and 0.6 ms (caught up at once)
    assert floor.late_ticks == 3
    summary = floor.summary()
    assert summary["late_us_max"] == pytest.approx(2600, abs=30)
    assert summary["late_fraction"] == pytest.approx(3 / 50)


def test_wait_until_sleeps_then_spins():
    clock = FakeClock(step_s=1e-6)
    slept = []

    def sleep(dt: float) -> None:
        slept.append(dt)
        clock.advance(dt)

    due = clock.now + 0.001
    woke = wait_until(due, 0.0002, clock=clock, sleep=sleep)
    assert woke >= due and woke - due < 2e-6
    assert slept == [pytest.approx(0.0008, abs=2e-6)]
