"""Recording of every frame of a run to a candump-format log (``candump -L``, python-can's writer).

The log is written through python-can's ``CanutilsLogWriter`` so that ``candump``/``canplayer``
and ``can.LogReader`` read it back. Received frames are marked ``R``, frames the master sent
``T`` (python-can's ``is_rx`` flag), which is what :mod:`hilbridge.master.replay` relies on.

The recorder is not thread-safe by itself: :class:`hilbridge.master.network.Network` calls it
under its own lock so that the line order of the log is the order in which the master handled
the frames (a late TPDO lands after the SYNC it was late for, live and in the replay alike).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import can


class FrameRecorder:
    """Writes python-can messages to a candump log and flushes them on demand.

    Args:
        path: log file (``.log``); truncated when the recorder is created.
        channel: channel name written for messages that carry none (candump needs one).
    """

    def __init__(self, path: str | os.PathLike[str], *, channel: str = "can0"):
        self.path = Path(path)
        self._writer = can.CanutilsLogWriter(self.path, channel=channel)
        self._closed = False
        self._pending: list[tuple[can.Message, float]] = []
        self.frames_written = 0

    @property
    def closed(self) -> bool:
        return self._closed

    def write(self, msg: can.Message) -> None:
        """Append one message (``msg.is_rx`` says R or T). Ignored once the recorder is closed.

        The line is formatted at the next :meth:`flush` (the messages are kept in order until
        then): formatting costs several µs a frame, and the cycle flushes once per cycle where it
        has time (realtime: right after the SYNC, while the drives answer), not on its way from
        the TPDOs to the RPDOs. The message must not be changed after it is written but for its timestamp
        (kept here: python-can's periodic task sends one message object again and again).
        """
        if self._closed:
            return
        self._pending.append((msg, msg.timestamp))

    def flush(self) -> None:
        """Write the lines of the messages written so far and push them to the OS, so that a crash
        after this call loses nothing before it."""
        if self._closed:
            return
        self._write_pending()
        self._writer.file.flush()

    def _write_pending(self) -> None:
        pending, self._pending = self._pending, []
        for msg, stamp in pending:
            if msg.timestamp != stamp:  # sent again since: python-can's periodic task reuses its message
                msg = copy.copy(msg)
                msg.timestamp = stamp
            self._writer.on_message_received(msg)
        self.frames_written += len(pending)

    def close(self) -> None:
        """Write what is pending, flush and close the file; idempotent."""
        if self._closed:
            return
        self._write_pending()
        self._closed = True
        self._writer.stop()
