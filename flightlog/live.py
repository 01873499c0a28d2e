"""The run's topics served live over the Foxglove WebSocket protocol (``land fly --foxglove``).

The recorder's writer thread hands each message it writes to run.mcap to :meth:`LiveView.tee`
(the same JSON bytes, schema and log time), so the 100 Hz loop never waits on a viewer and the
live view shows what the log holds. A failing view is counted and switched off; the recording
goes on. Open Foxglove at ``ws://HOST:PORT`` (127.0.0.1 by default: a viewer elsewhere needs the
host given on purpose).
"""

from __future__ import annotations

import warnings

MAX_ERRORS = 10      # a view that failed this often is switched off (the recording goes on)


class LiveViewError(RuntimeError):
    """The live view cannot start (one line: what and where)."""


class LiveView:
    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "landing-gcs"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                import foxglove
        except ImportError as exc:
            raise LiveViewError(f"the live view needs foxglove-sdk ({exc})") from None
        self._fg = foxglove
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx)
        except Exception as exc:  # noqa: BLE001 - the SDK's own error types vary by version
            raise LiveViewError(f"cannot serve the live view on {host}:{port} ({exc})") from None
        self.host = host
        self.port = int(self._server.port)
        self._channels: dict[str, object] = {}
        self.errors = 0
        self.sent = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def tee(self, topic: str, schema_name: str, schema_json: bytes, data: bytes, log_time_ns: int) -> None:
        """One message as run.mcap has it; never raises."""
        if self.errors >= MAX_ERRORS:
            return
        try:
            ch = self._channels.get(topic)
            if ch is None:
                schema = self._fg.Schema(name=schema_name, encoding="jsonschema", data=schema_json)
                ch = self._channels[topic] = self._fg.Channel(topic, schema=schema, message_encoding="json",
                                                              context=self._ctx)
            ch.log(data, log_time=int(log_time_ns))
            self.sent += 1
        except Exception:  # noqa: BLE001 - a viewer problem must not reach the recorder
            self.errors += 1

    def close(self) -> None:
        try:
            self._server.stop()
        except Exception:  # noqa: BLE001
            pass
