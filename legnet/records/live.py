"""The live stream over Foxglove's WebSocket protocol (foxglove-sdk): `legnet run --foxglove`, `legnet master
--foxglove`, `legnet replay --foxglove`, and what `legnet monitor ws://...` reads.

The server carries the channels of ``legnet.records.foxglove`` (the same messages a recording holds) plus
``/legnet/cycles`` (every CycleRecord, the recording's JSON). It runs on the SDK's own threads; logging from the event
loop costs a few microseconds a message. Trust boundary (docs/recording.md): it binds 127.0.0.1 unless told otherwise,
advertises no capability (no client publishing, services or parameters), so a client can only read the stream; anyone
who can reach the port can read it, and nothing authenticates them.
"""
from __future__ import annotations

import ipaddress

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


class LiveSink:
    """A FoxgloveView sink that logs to a foxglove Context (and so to its WebSocket server)."""

    def __init__(self, context, wall_offset_ns: int):
        import foxglove

        self.wall_offset_ns = wall_offset_ns
        self.channels = {}
        for topic, schema in {**JSON_SCHEMAS, CYCLES_TOPIC: CYCLE_SCHEMA}.items():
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

    def __init__(self, cfg, host: str, port: int, live=None, wall_offset_ns: int = 0):
        import foxglove
        from protocol.schedule import CycleSchedule

        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="legnet", host=host, port=port, context=self.context)
        except Exception as exc:  # the SDK raises its own error for a port in use or a bad address
            raise ConfigError(f"--foxglove {host}:{port}: cannot serve there ({exc})") from None
        self.host, self.port = host, self.server.port
        self.live = live
        self.sink = LiveSink(self.context, wall_offset_ns)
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
        self.server.stop()


def start_live_view(cfg, where: str, live=None, wall_offset_ns: int = 0, log=None) -> LiveView:
    host, port = parse_host_port(where)
    view = LiveView(cfg, host, port, live, wall_offset_ns)
    if log is not None:
        log(f"Foxglove live stream at {view.url}" + ("" if is_loopback(host) else
            " (not loopback: anyone who can reach this address can read the stream)"))
    return view
