"""What a frame decoder on a byte stream keeps between ``feed`` calls, shared by the timed link frames
(protocol/linkframe.py) and the IMU stream (protocol/imuframe.py). Sans-I/O: bytes in, nothing read or written."""
from __future__ import annotations


class StreamDecoder:
    """The bytes held for a frame not yet complete and the counts every stream decoder keeps: ``garbage`` bytes skipped
    while looking for a frame, ``frames`` delivered. A subclass sets ``MAGIC`` (the bytes every frame starts with) and
    parses frames in its own ``feed``."""

    MAGIC: bytes

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage = 0
        self.frames = 0

    @property
    def pending(self) -> int:
        """Bytes held for a frame not yet complete (a half-written frame if the peer went away)."""
        return len(self._buf)

    def reset(self) -> int:
        """Drop a partial frame (the stream was cut, or on reconnect); returns how many bytes were dropped, counted as
        garbage."""
        n = len(self._buf)
        self.garbage += n
        self._buf.clear()
        return n

    def _skip_to_magic(self) -> bool:
        """Drop the bytes before the first magic in the buffer, counted as garbage; False when there is none, and then
        only a last byte that may be the magic's first is kept."""
        buf = self._buf
        start = buf.find(self.MAGIC)
        if start < 0:
            keep = 1 if buf[-1:] == self.MAGIC[:1] else 0
            self.garbage += len(buf) - keep
            del buf[: len(buf) - keep]
            return False
        if start:
            self.garbage += start
            del buf[:start]
        return True
