"""CAN links through python-can (SPEC 11): one CAN (FD) frame per LegNet frame."""
from __future__ import annotations

import asyncio
import struct
import time

from legnet.links.base import RxFrame
from legnet.links.transport import TransportLink

CAN_ID_MASTER = 0x100  # SPEC 11: LegNet frames on CAN, one CAN frame per LegNet frame
CAN_ID_SLAVE_BASE = 0x110  # slave node n sends with 0x110 + n


class CanLink(TransportLink):
    """``can://INTERFACE/CHANNEL`` through python-can. One LegNet frame per CAN frame (SPEC 11): the master sends with
    id 0x100, slave node n with 0x110 + n; the data field is the LegNet characters (at most 8)."""

    def __init__(self, spec, params, clock, node: int | None = None):
        # a CAN frame is its own boundary: raw characters in a classic frame by default (a real CAN bench board);
        # framing=timed sends CAN FD frames carrying the first bit's link time too (emulators on one host)
        super().__init__(spec, params, clock, default_framing="timed" if spec.target.startswith("virtual/") else "raw")
        self.interface, _, self.channel = spec.target.partition("/")
        self.send_id = CAN_ID_MASTER if node is None else CAN_ID_SLAVE_BASE + node
        self._bus = None
        self._notifier = None

    async def _open(self) -> None:
        import can

        self._lost = asyncio.Event()
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False,
                                fd=self.timed)
        except (can.CanError, ImportError, ValueError) as exc:
            raise OSError(str(exc)) from None
        loop = asyncio.get_running_loop()
        self._notifier = can.Notifier(self._bus, [self._on_message], loop=loop)

    def _on_message(self, msg) -> None:
        is_master = self.send_id == CAN_ID_MASTER
        cid = msg.arbitration_id
        if msg.is_error_frame or msg.is_extended_id or (
            not CAN_ID_SLAVE_BASE <= cid < CAN_ID_SLAVE_BASE + 15 if is_master else cid != CAN_ID_MASTER
        ):
            return  # SPEC 11.3: the master hears 0x110..0x11e, the slaves hear 0x100; other traffic on the bus is not ours
        t = time.monotonic_ns()
        if not self.timed:
            self._on_bytes(bytes(msg.data), t)
            return
        data = bytes(msg.data)
        n = data[0] if data else 0
        if len(data) < 9 + n or not 1 <= n <= 8:
            self.counters["garbage_bytes"] += len(data)
            return
        (t_start,) = struct.unpack_from("<q", data, 1)
        self.counters["bytes_in"] += n
        self.counters["frames_in"] += 1
        self._rx.append(RxFrame(t_start, t_start + self.params.airtime_ns(n), data[9 : 9 + n]))
        self.rx_event.set()

    def _write(self, data: bytes, sender: int | None) -> None:
        import can

        if len(data) > (64 if self.timed else 8):
            raise OSError(f"{len(data)} bytes do not fit a CAN frame")
        can_id = self.send_id if sender is None else CAN_ID_SLAVE_BASE + sender
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=self.timed))
        except can.CanError as exc:
            raise OSError(str(exc)) from None

    def _write_timed(self, data: bytes, t_start_ns: int, sender: int | None) -> None:
        if len(data) > 8:
            raise OSError(f"LegNet frame of {len(data)} characters does not fit the CAN mapping")
        # CAN FD payload: LEN, T_START (8 bytes little-endian), the characters, padded to an FD length (SPEC 11.3)
        payload = bytes([len(data)]) + struct.pack("<q", t_start_ns) + data
        payload += bytes(_fd_length(len(payload)) - len(payload))
        self._write(payload, sender)

    def _teardown(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None



def _fd_length(n: int) -> int:
    for size in (8, 12, 16, 20, 24, 32, 48, 64):
        if n <= size:
            return size
    raise OSError(f"{n} bytes do not fit a CAN FD frame")

