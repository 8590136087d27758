"""Recording of every frame of a run to a candump-format log (``candump -L``, python-can's writer).

The log is written through python-can's ``CanutilsLogWriter`` so that ``candump``/``canplayer``
and ``can.LogReader`` read it back. Received frames are marked ``R``, frames the master sent
``T`` (python-can's ``is_rx`` flag), which is what :mod:`hilbridge.master.replay` relies on.

The recorder is not thread-safe by itself: :class:`hilbridge.master.network.Network` calls it
under its own lock so that the line order of the log is the order in which the master handled
the frames (a late TPDO lands after the SYNC it was late for, live and in the replay alike).
"""

from __future__ import annotations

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
        self.frames_written = 0

    @property
    def closed(self) -> bool:
        return self._closed

    def write(self, msg: can.Message) -> None:
        """Append one message (``msg.is_rx`` says R or T). Ignored once the recorder is closed."""
        if self._closed:
            return
        self._writer.on_message_received(msg)
        self.frames_written += 1

    def flush(self) -> None:
        """Push written lines to the OS so that a crash after this call loses nothing before it."""
        if not self._closed:
            self._writer.file.flush()

    def close(self) -> None:
        """Flush and close the file; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.stop()
