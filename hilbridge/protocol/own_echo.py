"""A bus object's own frames coming back to it, recognised so that they can be dropped unseen.

On python-can's ``udp_multicast`` interface every sender also receives each datagram it sent
(multicast loopback is a property of the sending socket, and turning it off would also hide the
frame from the other processes on the machine), and python-can cannot tell them apart: the
message carries no sender, every socket of the group binds the same port on the same address,
and ``receive_own_messages=True`` is refused. A drive that counts them as foreign, or a master
that records them as received, reports a bus that is not there.

:class:`OwnEcho` keeps the frames this bus object sent, in the order it sent them, until their
copy comes back. A socket gets its own datagrams in the order it sent them, so a received frame
equal to a pending one is that frame's copy; the ones pending before it were lost on the way
(a full receive buffer) and are forgotten with it. That order holds only for frames registered
and sent under one lock; a frame that another thread puts on the bus outside it (python-can's
periodic task: the master's heartbeat) is registered with :meth:`OwnEcho.sent_unordered` and
recognised by count, whatever the order of its copy among the others. A frame of another node equal to a pending
one of ours would be taken for our copy; CANopen gives every COB-ID one producer, so that needs
a second producer of the same frame, and even then one copy per frame sent is dropped, no more.
The filter is used only on a bus that loops its frames back: elsewhere nothing would ever come
back and a peer's equal frame would be dropped for nothing. (hilbridge.busport's udp_multicast
port sends from a socket of its own that the bus's socket filters out: the frames it sends never
come back and are not registered here; python-can's own sends still are.)

Pure bookkeeping (no I/O, no clock, no python-can); not thread-safe: the caller serialises
:meth:`sent` and :meth:`take` (the master and the drive host both hold their bus lock).
"""

from __future__ import annotations

from collections import deque

from hilbridge.errors import ConfigError

#: frames pending at most: the oldest is forgotten beyond this (an echo that never came)
DEFAULT_MAX_PENDING = 256
#: copies of one unordered frame expected at most (a periodic frame's copy comes back in ms)
MAX_UNORDERED = 8


class OwnEcho:
    """The frames sent and not yet seen back, oldest first.

    Args:
        max_pending: how many sent frames are remembered (the oldest is forgotten beyond).
    """

    __slots__ = ("_pending", "_unordered", "dropped", "lost")

    def __init__(self, max_pending: int = DEFAULT_MAX_PENDING):
        if max_pending < 1:
            raise ConfigError(f"max_pending must be >= 1, got {max_pending}", key="max_pending")
        self._pending: deque[tuple[int, bytes]] = deque(maxlen=max_pending)
        self._unordered: dict[tuple[int, bytes], int] = {}  # frame -> copies expected
        self.dropped = 0  # copies recognised (and so not handled)
        self.lost = 0  # sent frames whose copy never came (a later copy came first)

    def sent(self, cob_id: int, data: bytes) -> None:
        """A frame is about to be sent (call it before ``bus.send``: the copy may come back at once)."""
        self._pending.append((cob_id, data))

    def sent_unordered(self, cob_id: int, data: bytes) -> None:
        """A frame that goes out from another thread, in no known order with the others (a
        periodic task's): its copy is recognised by count, wherever it comes."""
        key = (cob_id, bytes(data))
        self._unordered[key] = min(self._unordered.get(key, 0) + 1, MAX_UNORDERED)

    def take(self, cob_id: int, data: bytes | bytearray) -> bool:
        """Whether this received frame is the copy of one we sent; if so it is consumed.

        ``data`` may be python-can's ``bytearray`` as it is (equal bytes compare equal)."""
        pending = self._pending
        key = (cob_id, data)
        if pending and pending[0] == key:  # the usual case: the oldest pending frame
            pending.popleft()
            self.dropped += 1
            return True
        if self._unordered:
            hashable = (cob_id, bytes(data))
            left = self._unordered.get(hashable)
            if left:
                if left == 1:
                    del self._unordered[hashable]
                else:
                    self._unordered[hashable] = left - 1
                self.dropped += 1
                return True
        for i, item in enumerate(pending):
            if item == key:
                for _ in range(i):  # their copies were lost: ours come back in order
                    pending.popleft()
                pending.popleft()
                self.lost += i
                self.dropped += 1
                return True
        return False

    def __len__(self) -> int:
        """Copies still expected (ordered and unordered)."""
        return len(self._pending) + sum(self._unordered.values())
