"""Transport faults of the emulated drives, for tests and fault campaigns: drop, silence, delay.

A :class:`FaultHooks` sits between the drive nodes and the bus inside ``DriveHost``
(``host.faults``). It acts on what a node *sends* (and, for a silenced node, on what it hears);
the nodes themselves are not told, as a real drive would not be told that its cable is cut.

* ``drop(match, node_id=None, count=None)``: frames for which ``match(frame)`` is true (all frames
  if ``match`` is None), from ``node_id`` only if given, are discarded; the next ``count`` of them,
  or all of them until the rule is cancelled. Returns the :class:`DropRule`, which counts.
* ``silence(node_id)`` / ``unsilence(node_id)``: the node is as if unplugged: it hears no frame
  from the bus (NMT, SDO, RPDO, heartbeats) and nothing it sends reaches the bus. Its own timers
  keep running, and SYNC still steps it with the plant (in lockstep the plant is one machine: the
  joint keeps the torque its drive applies). Un-silenced, it carries on from the state it reached.
* ``delay(node_id, delay_s)``: the node's frames are held ``delay_s`` seconds before they go
  out, in the order sent; ``delay(node_id, None)`` ends it (frames held keep their due time, and
  later frames queue behind them so that the node's frames never overtake each other).

Order for one outgoing frame: silenced -> dropped -> delayed -> sent. Times are those of the
host's clock (``DriveHost(time_fn=...)``): on a fake clock a held frame goes out in the first
``host.tick()`` at or after its due time, which makes a test exact; with the host's timer thread
it goes out when due (the thread sleeps until the earliest due frame).

The host calls :meth:`outgoing`, :meth:`hears`, :meth:`release` and :meth:`next_due_s`; tests call
the rest. All methods may be called from any thread.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass

from hilbridge.errors import ConfigError
from hilbridge.protocol.frames import Frame

FrameMatch = Callable[[Frame], bool]


@dataclass(slots=True)
class FaultCounters:
    """What the hooks did: frames ``dropped``, frames of silenced nodes not sent
    (``silenced_out``), frames a silenced node did not hear (``unheard``, once per node), frames
    ``delayed``."""

    dropped: int = 0
    silenced_out: int = 0
    unheard: int = 0
    delayed: int = 0


class DropRule:
    """One ``drop`` rule. ``remaining`` is None for a rule without a count; ``dropped`` counts."""

    def __init__(self, hooks: FaultHooks, match: FrameMatch | None, node_id: int | None, count: int | None):
        self._hooks = hooks
        self.match = match
        self.node_id = node_id
        self.remaining = count
        self.dropped = 0

    @property
    def active(self) -> bool:
        return self in self._hooks._rules

    def cancel(self) -> None:
        """Stop dropping (idempotent)."""
        self._hooks._remove(self)

    def _takes(self, frame: Frame, source: int | None) -> bool:
        if self.node_id is not None and source != self.node_id:
            return False
        return self.match is None or bool(self.match(frame))


class FaultHooks:
    """Drop, silence and delay for the nodes ``node_ids`` (see the module docstring).

    Args:
        node_ids: the nodes the host runs (a hook on another node id is an error).
        source_of: the node that sent a frame (by its COB-ID), None if none of them.
        wake: called when a frame is held, so that a timer can wait for its due time.
    """

    def __init__(self, node_ids: Collection[int], source_of: Callable[[Frame], int | None],
                 wake: Callable[[], None] = lambda: None):
        self._node_ids = frozenset(node_ids)
        self._source_of = source_of
        self._wake = wake
        self._lock = threading.Lock()
        self._rules: list[DropRule] = []
        self._silenced: set[int] = set()
        self._delay_s: dict[int, float] = {}
        self._held: dict[int, deque[tuple[float, Frame]]] = {}
        self.counters = FaultCounters()
        #: fast path for the host: False while no hook is set and nothing is held
        self.active = False

    # ------------------------------------------------------------------ the test-facing API
    def drop(self, match: FrameMatch | None = None, *, node_id: int | None = None,
             count: int | None = None) -> DropRule:
        """Discard outgoing frames for which ``match(frame)`` is true (every frame if None), only
        those of ``node_id`` if given; the next ``count`` of them, or all until ``cancel()``."""
        if node_id is not None:
            self._check(node_id)
        if count is not None and count < 1:
            raise ConfigError(f"must be at least 1 (or None for no limit), got {count}", key="count")
        rule = DropRule(self, match, node_id, count)
        with self._lock:
            self._rules.append(rule)
            self._update_active()
        return rule

    def silence(self, node_id: int) -> None:
        """The node hears nothing and sends nothing, as if unplugged, until :meth:`unsilence`."""
        self._check(node_id)
        with self._lock:
            self._silenced.add(node_id)
            self._update_active()

    def unsilence(self, node_id: int) -> None:
        """Plug the node back in (idempotent)."""
        self._check(node_id)
        with self._lock:
            self._silenced.discard(node_id)
            self._update_active()

    def is_silenced(self, node_id: int) -> bool:
        return node_id in self._silenced

    def delay(self, node_id: int, delay_s: float | None) -> None:
        """Hold every frame the node sends for ``delay_s`` (s) before it goes out; None ends it."""
        self._check(node_id)
        if delay_s is not None and not delay_s > 0:
            raise ConfigError(f"must be positive (or None to end the delay), got {delay_s}", key="delay_s")
        with self._lock:
            if delay_s is None:
                self._delay_s.pop(node_id, None)
            else:
                self._delay_s[node_id] = float(delay_s)
            self._update_active()

    def clear(self) -> None:
        """Every hook off: rules cancelled, nodes un-silenced, delays ended (held frames still go
        out at their due time)."""
        with self._lock:
            self._rules.clear()
            self._silenced.clear()
            self._delay_s.clear()
            self._update_active()

    @property
    def held(self) -> int:
        """Frames held by a delay, not sent yet."""
        with self._lock:
            return sum(len(q) for q in self._held.values())

    # ------------------------------------------------------------------ the host's side
    def hears(self, node_id: int) -> bool:
        """Whether a received frame reaches this node (False while it is silenced; counted)."""
        if node_id in self._silenced:
            with self._lock:
                self.counters.unheard += 1
            return False
        return True

    def outgoing(self, frames: Iterable[Frame], now_s: float) -> list[Frame]:
        """The frames to send now, of ``frames`` just produced at ``now_s``; the rest are
        discarded or held."""
        out: list[Frame] = []
        held = False
        with self._lock:
            for frame in frames:
                source = self._source_of(frame)
                if source in self._silenced:
                    self.counters.silenced_out += 1
                    continue
                rule = next((r for r in self._rules if r._takes(frame, source)), None)
                if rule is not None:
                    rule.dropped += 1
                    self.counters.dropped += 1
                    if rule.remaining is not None:
                        rule.remaining -= 1
                        if rule.remaining == 0:
                            self._rules.remove(rule)
                            self._update_active()
                    continue
                if source is None:
                    out.append(frame)
                    continue
                queue = self._held.get(source)
                delay_s = self._delay_s.get(source)
                if delay_s is None and not queue:
                    out.append(frame)
                    continue
                # behind what is already held: a node's frames never overtake each other
                due_s = now_s + (delay_s or 0.0)
                if queue:
                    due_s = max(due_s, queue[-1][0])
                self._held.setdefault(source, deque()).append((due_s, frame))
                self.counters.delayed += delay_s is not None
                held = True
            if held:
                self._update_active()
        if held:
            self._wake()
        return out

    def release(self, now_s: float) -> list[Frame]:
        """Held frames due at ``now_s``, in the order they were sent (per node)."""
        if not self._held:
            return []
        out: list[Frame] = []
        with self._lock:
            for node_id in sorted(self._held):
                queue = self._held[node_id]
                while queue and queue[0][0] <= now_s:
                    out.append(queue.popleft()[1])
                if not queue:
                    del self._held[node_id]
            self._update_active()
        return out

    def next_due_s(self) -> float | None:
        """The due time of the earliest held frame, None if none is held."""
        with self._lock:
            return min((q[0][0] for q in self._held.values()), default=None)

    def discard_held(self) -> int:
        """Forget the held frames (the host stopped); returns how many there were."""
        with self._lock:
            n = sum(len(q) for q in self._held.values())
            self._held.clear()
            self._update_active()
        return n

    # ------------------------------------------------------------------ internals
    def _check(self, node_id: int) -> None:
        if node_id not in self._node_ids:
            raise ConfigError(f"no drive with node id {node_id} on this host (nodes {sorted(self._node_ids)})",
                              key="node_id")

    def _remove(self, rule: DropRule) -> None:
        with self._lock:
            if rule in self._rules:
                self._rules.remove(rule)
            self._update_active()

    def _update_active(self) -> None:
        # under self._lock
        self.active = bool(self._rules or self._silenced or self._delay_s or self._held)
