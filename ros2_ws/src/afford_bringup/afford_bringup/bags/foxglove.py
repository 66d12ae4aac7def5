"""The live view of `afford team CONFIG --foxglove [PORT]`: the recorder node's topic
discovery, with a Foxglove WebSocket server (the `foxglove-sdk` package) as its sink
instead of a bag. Each ROS topic becomes a Foxglove channel with its ros2msg schema and
its CDR messages as they arrive, so the Foxglove app (Open connection -> Foxglove
WebSocket -> ws://127.0.0.1:PORT) shows the run: /viz/markers in a 3D panel, poses,
affordances, the episode summary on /diagnostics. Served on localhost only.
"""

from __future__ import annotations

from sim_node.errors import ConfigError

from .format import TopicInfo, message_definition

DEFAULT_PORT = 8765
NODE_NAME = "foxglove_bridge"


class FoxgloveSink:
    """Same interface as BagWriter (add_topic, update_qos, write, flush, close)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1"):
        import foxglove

        self._foxglove = foxglove
        try:
            self.server = foxglove.start_server(name="afford", host=host, port=port)
        except Exception as exc:  # the SDK raises its own error types for a taken port
            raise ConfigError(f"--foxglove {port}: cannot serve on {host}:{port} ({exc})") from None
        self.port = self.server.port
        self.topics: dict[str, TopicInfo] = {}
        self._channels = {}

    def add_topic(self, info: TopicInfo) -> None:
        if info.name in self._channels:
            return
        if not info.definition:
            info.definition = message_definition(info.type)
        schema = self._foxglove.Schema(name=info.type, encoding="ros2msg", data=info.definition.encode())
        self._channels[info.name] = self._foxglove.Channel(info.name, schema=schema, message_encoding="cdr")
        self.topics[info.name] = info

    def update_qos(self, name: str, qos: list[dict], type_hash_value: str = "") -> None:
        if qos:
            self.topics[name].qos = qos

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._channels[topic].log(data, log_time=log_time_ns)
        self.topics[topic].count += 1

    def flush(self) -> None:
        """Nothing to flush: messages go out as they are logged."""

    def close(self) -> None:
        self.server.stop()
