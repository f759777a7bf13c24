"""The live stream over Foxglove's WebSocket protocol (foxglove-sdk): `legnet run --foxglove`, `legnet master
--foxglove`, `legnet replay --foxglove`, and what `legnet monitor ws://...` reads.

The server carries the channels of ``legnet.records.foxglove`` (the same messages a recording holds) plus
``/legnet/cycles`` (every CycleRecord, the recording's JSON) and, with the fused body state, ``/legnet/imu`` and
``/legnet/estimate/body`` (legnet/analysis/bodylive.py). It runs on the SDK's own threads; logging from the event
loop costs a few microseconds a message. Trust boundary (docs/recording.md): it binds 127.0.0.1 unless told otherwise,
advertises no capability (no client publishing, services or parameters), so a client can only read the stream; anyone
who can reach the port can read it, and nothing authenticates them.
"""
from __future__ import annotations

import ipaddress
import socket
import threading

from foxglove.messages import FrameTransforms, PoseInFrame, SceneUpdate

from legnet.config import ConfigError
from legnet.records.foxglove import (
    JSON_SCHEMAS,
    POSE_TOPIC,
    SCENE_TOPIC,
    TF_TOPIC,
    FoxgloveView,
)
from legnet.records.recording import CYCLE_SCHEMA, CYCLES_TOPIC, cycle_message

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765  # Foxglove's default port
PROTOBUF_TOPICS = {TF_TOPIC: FrameTransforms, POSE_TOPIC: PoseInFrame, SCENE_TOPIC: SceneUpdate}
# The Foxglove WebSocket protocol's long-standing subprotocol name, which older Foxglove, Lichtblick up to 1.21 and
# roslibjs clients offer alone, and the SDK server's own name: the SDK answers HTTP 400 to the old name alone
# (docs/background.md#libraries), so the server's front offers the new name for such a client and answers with the old.
OLD_SUBPROTOCOL, SDK_SUBPROTOCOL = "foxglove.websocket.v1", "foxglove.sdk.v1"
_HANDSHAKE_LIMIT = 16384  # bytes of HTTP headers a handshake may have
_HANDSHAKE_TIMEOUT_S = 10.0


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST``, ``:PORT`` or ``PORT``; the missing part takes 127.0.0.1 / 8765."""
    text = (text or "").strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = (text, "") if not text.isdigit() else ("", text)
    host = host.strip("[]") or DEFAULT_HOST
    try:
        p = int(port) if port else DEFAULT_PORT
    except ValueError:
        raise ConfigError(f"--foxglove {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8765") from None
    if not 0 <= p <= 65535:
        raise ConfigError(f"--foxglove {text!r}: port must be 0..65535")
    return host, p


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _read_headers(sock) -> tuple[bytes, bytes]:
    """An HTTP message's header block (up to the blank line) and what came after it; (b"", data) if it never ended."""
    data = b""
    while b"\r\n\r\n" not in data:
        if len(data) > _HANDSHAKE_LIMIT:
            return b"", data
        chunk = sock.recv(4096)
        if not chunk:
            return b"", data
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _set_subprotocol(headers: bytes, value: str) -> bytes:
    """``headers`` with every Sec-WebSocket-Protocol line replaced by one carrying ``value``."""
    lines = headers[:-4].split(b"\r\n")
    kept = [ln for ln in lines if not ln.lower().startswith(b"sec-websocket-protocol:")]
    return b"\r\n".join(kept + [f"Sec-WebSocket-Protocol: {value}".encode()]) + b"\r\n\r\n"


def _offered_subprotocols(headers: bytes) -> list[str]:
    offered = []
    for ln in headers.split(b"\r\n"):
        if ln.lower().startswith(b"sec-websocket-protocol:"):
            offered += [p.strip() for p in ln.split(b":", 1)[1].decode("latin-1").split(",")]
    return offered


class SubprotocolFront:
    """The live server's listening socket: each connection is piped to the SDK's server on loopback, and a WebSocket
    handshake that offers only ``foxglove.websocket.v1`` is offered to the SDK as ``foxglove.sdk.v1`` and answered
    with the name the client offered (the frames are the same protocol's). Plain threads, as the SDK's own are: the
    event loop never waits on a client."""

    def __init__(self, host: str, port: int, backend_port: int):
        self.backend = ("127.0.0.1", backend_port)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.listener = socket.create_server((host, port), family=family)
        self.port = self.listener.getsockname()[1]
        self._socks: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False
        threading.Thread(target=self._accept, name="legnet-foxglove-front", daemon=True).start()

    def _track(self, sock) -> bool:
        with self._lock:
            if self._closed:
                sock.close()
                return False
            self._socks.add(sock)
            return True

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            if self._track(client):
                threading.Thread(target=self._serve, args=(client,), daemon=True).start()

    def _serve(self, client) -> None:
        backend = None
        try:
            client.settimeout(_HANDSHAKE_TIMEOUT_S)
            request, rest = _read_headers(client)
            if not request:
                return
            renamed = OLD_SUBPROTOCOL in (offered := _offered_subprotocols(request)) and SDK_SUBPROTOCOL not in offered
            if renamed:
                request = _set_subprotocol(request, SDK_SUBPROTOCOL)
            backend = socket.create_connection(self.backend, timeout=_HANDSHAKE_TIMEOUT_S)
            if not self._track(backend):
                return
            backend.sendall(request + rest)
            response, after = _read_headers(backend)
            if not response:
                client.sendall(after)
                return
            if renamed and response.split(b"\r\n", 1)[0].split(b" ")[1:2] == [b"101"]:
                response = _set_subprotocol(response, OLD_SUBPROTOCOL)
            client.sendall(response + after)
            client.settimeout(None)
            backend.settimeout(None)
            threading.Thread(target=self._pipe, args=(backend, client), daemon=True).start()
            self._pipe(client, backend)
        except OSError:
            pass
        finally:
            for s in (client, backend):
                if s is not None:
                    self._drop(s)

    def _pipe(self, src, dst) -> None:
        try:
            while chunk := src.recv(65536):
                dst.sendall(chunk)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def _drop(self, sock) -> None:
        with self._lock:
            self._socks.discard(sock)
        sock.close()

    def stop(self) -> None:
        with self._lock:
            self._closed = True
            socks, self._socks = list(self._socks), set()
        try:  # wakes the accepting thread (a close alone leaves it blocked, holding the port)
            self.listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.listener.close()
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()


class LiveSink:
    """A FoxgloveView sink that logs to a foxglove Context (and so to its WebSocket server)."""

    def __init__(self, context, wall_offset_ns: int, extra_schemas: dict | None = None):
        import foxglove

        self.wall_offset_ns = wall_offset_ns
        self.channels = {}
        for topic, schema in {**JSON_SCHEMAS, CYCLES_TOPIC: CYCLE_SCHEMA, **(extra_schemas or {})}.items():
            self.channels[topic] = foxglove.Channel(topic, schema=foxglove.Schema(
                name=schema["title"], encoding="jsonschema", data=__import__("json").dumps(schema).encode()),
                message_encoding="json", context=context)
        for topic, cls in PROTOBUF_TOPICS.items():
            sch = cls.get_schema()
            self.channels[topic] = foxglove.Channel(topic, schema=foxglove.Schema(
                name=sch.name, encoding=sch.encoding, data=sch.data), message_encoding="protobuf", context=context)

    def log(self, topic: str, link_time_ns: int, payload) -> None:
        ch = self.channels[topic]
        ch.log(payload if isinstance(payload, dict) else payload.encode(), log_time=link_time_ns + self.wall_offset_ns)


class LiveView:
    """A running Foxglove server fed by a record source (a master, a replay) and, if given, the live pose."""

    def __init__(self, cfg, host: str, port: int, live=None, wall_offset_ns: int = 0, body=None):
        import foxglove
        from protocol.schedule import CycleSchedule

        self.context = foxglove.Context()
        try:
            self.front = SubprotocolFront(host, port, 0)
        except OSError as exc:  # a port in use, an address not of this host
            raise ConfigError(f"--foxglove {host}:{port}: cannot serve there ({exc.strerror or exc})") from None
        try:
            # the SDK's server listens on loopback only, behind the front
            self.server = foxglove.start_server(name="legnet", host="127.0.0.1", port=0, context=self.context)
        except Exception as exc:  # the SDK raises its own error type
            self.front.stop()
            raise ConfigError(f"--foxglove {host}:{port}: cannot serve there ({exc})") from None
        self.front.backend = ("127.0.0.1", self.server.port)
        self.host, self.port = host, self.front.port
        self.live = live
        extra = {}
        if body is not None:  # the fused body state (legnet/analysis/bodylive.py): its IMU and estimate channels
            from legnet.analysis.bodylive import BODY_SCHEMA, BODY_TOPIC, IMU_SCHEMA, IMU_TOPIC, body_message, imu_message

            extra = {IMU_TOPIC: IMU_SCHEMA, BODY_TOPIC: BODY_SCHEMA}

            def on_state(record, chunk, state):
                self.sink.log(IMU_TOPIC, record.sample_time_ns, imu_message(record.cycle, chunk))
                self.sink.log(BODY_TOPIC, record.sample_time_ns, body_message(state))

            body.on_state.append(on_state)
        self.sink = LiveSink(self.context, wall_offset_ns, extra)
        self.view = FoxgloveView(cfg.protocol.n_slaves, CycleSchedule(cfg.protocol).slack_ns,
                                 calibration=live.calibration if live is not None else None,
                                 hip_positions_m=cfg.robot.hip_positions_m, wall_offset_ns=wall_offset_ns)
        self.view.sinks.append(self.sink)
        self.messages = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _on_record(self, record) -> None:
        self.sink.log(CYCLES_TOPIC, record.sample_time_ns, cycle_message(record))
        if self.live is None:
            self.view.publish(record, None)

    def consumer(self, source):
        """Hooks in before the first cycle: every record, and every estimate of the live pose. ``source``: a network
        (its ``master``), a MasterRun, or a replay player."""
        src = getattr(source, "master", source)
        src.on_record.append(self._on_record)
        if hasattr(src, "on_mgmt"):
            self.view.hook_master(src)
        if self.live is not None:
            self.live.on_estimate.append(self.view.publish)

        async def nothing():
            return None

        return nothing()

    def stop(self) -> None:
        self.front.stop()
        self.server.stop()


def start_live_view(cfg, where: str, live=None, wall_offset_ns: int = 0, log=None, body=None) -> LiveView:
    host, port = parse_host_port(where)
    view = LiveView(cfg, host, port, live, wall_offset_ns, body)
    if log is not None:
        log(f"Foxglove live stream at {view.url}" + ("" if is_loopback(host) else
            " (not loopback: anyone who can reach this address can read the stream)"))
    return view
