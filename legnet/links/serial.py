"""Serial ports (pyserial) and pseudo-terminals: a real bench board's UART, or an emulator on the far side of a pty."""
from __future__ import annotations

import asyncio
import os
import time

from legnet.links.transport import BACKOFF_FIRST_S, MAX_CHUNK, TransportLink


class SerialLink(TransportLink):
    """pyserial: device paths, ptys, and any pyserial URL (``loop://`` included)."""

    def __init__(self, spec, params, clock):
        path = spec.target if spec.scheme == "serial" else spec.url.split("?")[0]
        is_pty = path.startswith("/dev/pts/") or path.startswith("/dev/pty") or "://" in path
        pty = is_pty or _is_pty(path)
        # a real serial device is a bench board: raw characters; a pty is another legnet process: timed frames
        super().__init__(spec, params, clock, default_pace=pty or not os.path.exists(path),
                         default_framing="timed" if pty and "://" not in path else "raw")
        self.path = path
        self.baud = int(spec.opt("baud", params.baud, int))
        self._serial = None
        self._poll: asyncio.Task | None = None

    async def _open(self) -> None:
        import serial

        self._lost = asyncio.Event()
        try:
            self._serial = serial.serial_for_url(self.path, baudrate=self.baud, timeout=0, write_timeout=0)
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None
        loop = asyncio.get_running_loop()
        try:
            fd = self._serial.fileno()
            loop.add_reader(fd, self._readable)
            self._fd = fd
        except (AttributeError, NotImplementedError, OSError, ValueError):
            self._fd = None  # loop:// and other URL handlers: poll
            self._poll = loop.create_task(self._poll_loop())

    def _readable(self) -> None:
        t = time.monotonic_ns()
        try:
            data = os.read(self._fd, MAX_CHUNK)
        except BlockingIOError:
            return
        except OSError as exc:  # the far end of a pty closed (EIO), a USB adapter unplugged
            self._connection_lost(f"read failed: {exc}")
            return
        if not data:
            self._connection_lost("end of file")
            return
        self._on_bytes(data, t)

    async def _poll_loop(self) -> None:
        while True:
            try:
                data = self._serial.read(MAX_CHUNK)
            except Exception as exc:  # pyserial raises its own types per handler
                self._connection_lost(f"read failed: {exc}")
                return
            if data:
                self._on_bytes(data, time.monotonic_ns())
            await asyncio.sleep(0.0005)

    def _write(self, data: bytes, sender: int | None) -> None:
        try:
            self._serial.write(data)
        except Exception as exc:
            raise OSError(str(exc)) from None

    def _teardown(self) -> None:
        if self._poll is not None:
            self._poll.cancel()
            self._poll = None
        if self._serial is not None:
            if getattr(self, "_fd", None) is not None:
                try:
                    asyncio.get_event_loop().remove_reader(self._fd)
                except Exception:
                    pass
                self._fd = None
            try:
                self._serial.close()
            except Exception:
                pass
            self._serial = None


def _is_pty(path: str) -> bool:
    try:
        real = os.path.realpath(path)
        return real.startswith("/dev/pts/")
    except OSError:
        return False



class PtyLink(TransportLink):
    """``pty://[?link=PATH]``: make a pseudo-terminal and serve on its master side; the peer opens the printed
    ``/dev/pts/N`` (or the symlink PATH) as ``serial://``. The pty outlives its peers, so a peer that dies and comes back
    on the same path is reconnected (a read error while no peer has it open is "down", retried with back-off)."""

    def __init__(self, spec, params, clock):
        super().__init__(spec, params, clock)
        import tty

        self._fd, peer_fd = os.openpty()
        tty.setraw(peer_fd)
        self.path = os.ttyname(peer_fd)
        os.close(peer_fd)
        os.set_blocking(self._fd, False)
        self.send_while_down = True  # syncs go out before any peer has opened the pty, so a new peer hears them at once
        self.symlink = spec.options.get("link")
        if self.symlink:
            try:
                os.unlink(self.symlink)
            except FileNotFoundError:
                pass
            os.symlink(self.path, self.symlink)
        self._reading = False

    async def _open(self) -> None:
        self._lost = asyncio.Event()  # never set: the pty outlives its peers
        self.peer = False
        self._peer_delay = BACKOFF_FIRST_S
        self._add_reader()

    def _add_reader(self) -> None:
        if not self._closing and not self._reading:
            asyncio.get_running_loop().add_reader(self._fd, self._readable)
            self._reading = True

    def _readable(self) -> None:
        t = time.monotonic_ns()
        try:
            data = os.read(self._fd, MAX_CHUNK)
        except BlockingIOError:
            return
        except OSError:  # EIO: no process has the peer side open (yet, or any more): look again later, backing off
            if self.peer:
                self.counters["disconnects"] += 1
                self.last_error = "peer closed the pty"
            self.peer = False
            asyncio.get_running_loop().remove_reader(self._fd)
            self._reading = False
            asyncio.get_running_loop().call_later(self._peer_delay, self._add_reader)
            self._peer_delay = min(self._peer_delay * 2, 0.5)  # a returning peer is found within half a second
            return
        if not self.peer:
            self.peer = True
            self.counters["connects"] += 1
            self._peer_delay = BACKOFF_FIRST_S
        self._on_bytes(data, t)

    def _write(self, data: bytes, sender: int | None) -> None:
        try:
            os.write(self._fd, data)
        except (BlockingIOError, OSError):
            self.counters["dropped_out"] += 1  # no peer: the pty's buffer is full or closed; not a link failure

    def _teardown(self) -> None:
        if self._reading:
            asyncio.get_event_loop().remove_reader(self._fd)
            self._reading = False
        if self._closing:
            os.close(self._fd)
            if self.symlink:
                try:
                    os.unlink(self.symlink)
                except OSError:
                    pass


