"""A small Python client of the studio's HTTP API, for scripts, tests and benchmarks.

It talks to a server the way the page does (``static/studio.js``): JSON POSTs,
PNG uploads, and the server-sent event stream of a run. Every connection is
closed before a call returns.

Examples
--------
>>> from otsil.shapes import sphere
>>> with running(make_server(sphere(), 32)) as server:
...     client = Client(server.server_address[1])
...     info = client.start()
...     (info["width"], client.mask().shape)
(32, (32, 32))
"""

from __future__ import annotations

import base64
import contextlib
import http.client
import io
import json
import threading
from collections.abc import Iterator

import numpy as np

from otsil.studio.server import StudioServer, make_server  # noqa: F401 (the example)

__all__ = ["Client", "running", "frame_image"]


@contextlib.contextmanager
def running(server: StudioServer) -> Iterator[StudioServer]:
    """Serve ``server`` in a thread for the duration of the block, then close it."""
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05})
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


class Client:
    """Requests to a studio on 127.0.0.1 (``port``) with this page's session token."""

    def __init__(self, port: int, session: str | None = None):
        self.port, self.session = port, session

    def request(self, method, path, body=None, headers=None, content_type="application/json"):
        """``(status, headers dict, body bytes)`` of one request."""
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
        try:
            h = dict(headers or {})
            if body is not None:
                h.setdefault("Content-Type", content_type)
                if not isinstance(body, bytes):
                    body = json.dumps(body).encode()
            conn.request(method, path, body=body, headers=h)
            response = conn.getresponse()
            data = response.read()
            return response.status, {k.lower(): v for k, v in response.getheaders()}, data
        finally:
            conn.close()

    def url(self, path: str, **params) -> str:
        q = "&".join(f"{k}={v}" for k, v in {"s": self.session, **params}.items())
        return f"{path}?{q}"

    def post(self, path, body=None, **kw):
        return self.request("POST", self.url(path), {} if body is None else body, **kw)

    def get(self, path, **params):
        return self.request("GET", self.url(path, **params))

    def ok(self, method: str, path: str, body=None, **params):
        """The JSON (or raw bytes) answer of a request that must succeed."""
        status, headers, data = (
            self.post(path, body) if method == "POST" else self.get(path, **params)
        )
        if status != 200:
            raise AssertionError(f"{method} {path}: {status} {data[:300]!r}")
        if headers.get("content-type", "").startswith("application/json"):
            return json.loads(data)
        return data

    def start(self) -> dict:
        """A new page session (as the page does on load)."""
        info = self.ok("POST", "/api/session", {})
        self.session = info["session"]
        return info

    def mask(self, which: str = "edited") -> np.ndarray:
        from PIL import Image

        return np.array(Image.open(io.BytesIO(self.ok("GET", "/api/mask.png", which=which)))) > 127

    def events(self, on_event=None) -> list[tuple[str, dict]]:
        """Read the run's event stream to its end; ``on_event(name, data)`` sees each event."""
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
        out = []
        try:
            conn.request("GET", self.url("/api/events"))
            response = conn.getresponse()
            if response.status != 200:
                raise AssertionError(f"events: {response.status} {response.read()[:300]!r}")
            name, data = None, []
            while True:
                line = response.readline()
                if not line:
                    break
                line = line.decode().rstrip("\n")
                if line.startswith("event: "):
                    name = line[7:]
                elif line.startswith("data: "):
                    data.append(line[6:])
                elif line == "" and name is not None:
                    out.append((name, json.loads("\n".join(data))))
                    if on_event is not None:
                        on_event(*out[-1])
                    name, data = None, []
            response.close()
        finally:
            conn.close()
        return out


def frame_image(data: dict) -> np.ndarray:
    """The RGB frame of a ``frame`` event."""
    from PIL import Image

    return np.array(Image.open(io.BytesIO(base64.b64decode(data["png"]))))
