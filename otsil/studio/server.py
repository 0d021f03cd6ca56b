"""The studio's HTTP side: a threading server, JSON endpoints and a server-sent event stream.

Safety, since a local server is reachable from any web page the user opens:

- it binds to ``127.0.0.1`` unless told otherwise;
- every request must carry a ``Host`` header naming this server (a page
  served from an attacker's domain that resolves to 127.0.0.1, *DNS
  rebinding*, sends its own domain), and an ``Origin``, when present, must be
  this server's; ``Sec-Fetch-Site`` must say same-origin when the browser
  sends it; no CORS headers are ever sent and preflights are refused;
- every POST body has a size limit and a checked type (JSON objects, PNG
  masks), and each page gets its own unguessable session token.

Endpoints (``s`` is the session token from ``POST /api/session``)::

    GET  /                          the page; /static/NAME its scripts and style
    POST /api/session               a new page session and its settings
    GET  /api/mask.png?s&which=     original or edited mask (PNG)
    GET  /api/shaded.png?s          the shaded mesh with the edited outline
    GET  /api/handles?s&n=          control points spread along the edited outline
    POST /api/pivot?s               {"box"} -> the proposed pivot of a selection
    POST /api/preview?s             an edit, computed but not kept -> PNG
    POST /api/edit?s                an edit, kept; /api/undo, /api/reset
    POST /api/upload?s              an edited mask (PNG body)
    POST /api/follow?s              start the morph (options JSON); /api/stop
    GET  /api/events?s              the run's events (text/event-stream)
    GET  /api/download/NAME?s       mask.png, final.obj, animation.gif
"""

from __future__ import annotations

import io
import json
import re
import secrets
import socket
import sys
import tempfile
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from otsil.mesh import Mesh
from otsil.studio.session import (
    STRATEGIES,
    WARP_METHODS,
    Busy,
    FollowOptions,
    Session,
    png_bytes,
)

__all__ = ["StudioServer", "make_server", "serve", "MAX_JSON_BYTES", "MAX_UPLOAD_BYTES"]

MAX_JSON_BYTES = 64 * 1024
MAX_UPLOAD_BYTES = 4 * 1024 * 1024
MAX_SESSIONS = 8
_KEEPALIVE_S = 10.0  # an SSE comment this often, so a closed tab is noticed
_POLL_S = 0.5  # how often an idle event stream checks whether the server is closing
_STATIC = {
    "index.html": "text/html; charset=utf-8",
    "studio.js": "text/javascript; charset=utf-8",
    "studio.css": "text/css; charset=utf-8",
}
_LOOPBACK = ("127.0.0.1", "localhost", "[::1]")


class _Refused(Exception):
    """A request answered with an error status and a one-line message for the page."""

    def __init__(self, status: HTTPStatus, message: str):
        super().__init__(message)
        self.status = status


class StudioServer(ThreadingHTTPServer):
    """The studio's HTTP server: one mesh, a session per page.

    Parameters
    ----------
    address : (host, port)
        Where to listen; port 0 picks a free one (see :attr:`url`).
    mesh : Mesh
        The mesh to edit, in the camera's frame (normalised).
    resolution : int
        Square image size of the silhouette, in pixels.
    name : str
        The mesh's name, shown on the page.
    """

    daemon_threads = False  # server_close joins the handlers: no socket outlives the server
    block_on_close = True

    def __init__(self, address, mesh: Mesh, resolution: int = 256, name: str = "mesh"):
        Session(mesh, resolution, name=name)  # refuse a bad mesh or size before listening
        self.mesh, self.resolution, self.mesh_name = mesh, resolution, name
        self.sessions: dict[str, Session] = {}
        self.closing = threading.Event()
        self._lock = threading.Lock()
        super().__init__(address, _Handler)
        host, port = self.server_address[:2]
        self.allowed_hosts = _allowed_hosts(address[0], port)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        if host in ("0.0.0.0", "::", ""):
            host = "127.0.0.1"
        return f"http://{'[' + host + ']' if ':' in host else host}:{port}/"

    def new_session(self) -> tuple[str, Session]:
        session = Session(self.mesh, self.resolution, name=self.mesh_name)
        token = secrets.token_urlsafe(18)
        with self._lock:
            if len(self.sessions) >= MAX_SESSIONS:  # forget the oldest idle page
                for old, s in list(self.sessions.items()):
                    if s.run is None or s.run.finished:
                        del self.sessions[old]
                        break
                else:
                    raise _Refused(
                        HTTPStatus.SERVICE_UNAVAILABLE,
                        f"{MAX_SESSIONS} pages are running morphs; stop one and reload",
                    )
            self.sessions[token] = session
        return token, session

    def session(self, token: str | None) -> Session:
        with self._lock:
            session = self.sessions.get(token or "")
        if session is None:
            raise _Refused(HTTPStatus.NOT_FOUND, "unknown or expired session; reload the page")
        return session

    def server_close(self) -> None:
        """Stop every run and event stream, then close the socket and join the handlers."""
        self.closing.set()
        with self._lock:
            sessions = list(self.sessions.values())
        for s in sessions:
            s.stop()
        for s in sessions:
            if s.run is not None:
                s.run.join(timeout=30)
        super().server_close()


def _allowed_hosts(host: str, port: int) -> set[str]:
    names = set(_LOOPBACK)
    if host in ("0.0.0.0", "::", ""):  # every interface: also the machine's own names
        fqdn = socket.getfqdn()
        names |= {socket.gethostname(), fqdn}
        try:
            names |= set(socket.gethostbyname_ex(socket.gethostname())[2])
        except OSError:
            pass
    else:
        names.add(f"[{host}]" if ":" in host else host)
    return {n.lower() for n in names} | {f"{n}:{port}".lower() for n in names}


class _Handler(BaseHTTPRequestHandler):
    server: StudioServer
    server_version = "otsil-studio"
    protocol_version = "HTTP/1.0"  # one request per connection; the event stream ends by closing

    def log_message(self, format, *args):  # noqa: A002 (the base class's name)
        pass  # a local tool: no access log on the user's terminal

    # ------------------------------------------------------------------ dispatch

    def do_GET(self):
        self._dispatch("GET")

    def do_POST(self):
        self._dispatch("POST")

    def do_OPTIONS(self):  # a CORS preflight: this server never answers one
        self._dispatch("OPTIONS")

    def do_PUT(self):
        self._dispatch("PUT")

    def do_DELETE(self):
        self._dispatch("DELETE")

    def _dispatch(self, method: str) -> None:
        try:
            self._check_origin()
            url = urlsplit(self.path)
            query = {k: v[-1] for k, v in parse_qs(url.query).items()}
            route = _ROUTES.get((method, url.path))
            if route is None and method == "GET" and url.path.startswith("/static/"):
                route = _Handler._static
            if route is None:
                known = any(path == url.path for _, path in _ROUTES)
                raise _Refused(
                    HTTPStatus.METHOD_NOT_ALLOWED if known else HTTPStatus.NOT_FOUND,
                    f"no {method} {url.path} here",
                )
            route(self, url.path, query)
        except _Refused as err:
            self._send_json({"error": str(err)}, err.status)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page went away
        except Exception as err:  # a bug: tell the page, keep serving
            self.log_error("%s", f"{type(err).__name__}: {err}")
            import traceback

            traceback.print_exc(file=sys.stderr)
            self._send_json({"error": f"internal error: {err}"}, HTTPStatus.INTERNAL_SERVER_ERROR)

    def _check_origin(self) -> None:
        host = (self.headers.get("Host") or "").strip().lower()
        if host not in self.server.allowed_hosts:
            raise _Refused(
                HTTPStatus.FORBIDDEN,
                f"Host {host!r} is not this studio's; open {self.server.url} directly",
            )
        origin = self.headers.get("Origin")
        if origin is not None and not (
            origin.lower().startswith("http://")
            and origin.lower()[len("http://") :] in self.server.allowed_hosts
        ):
            raise _Refused(HTTPStatus.FORBIDDEN, f"requests from {origin} are refused")
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            raise _Refused(HTTPStatus.FORBIDDEN, f"{site} requests are refused")
        if self.command == "OPTIONS":
            raise _Refused(HTTPStatus.FORBIDDEN, "cross-origin requests are refused")

    # ------------------------------------------------------------------ responses

    def _send(self, body: bytes, content_type: str, status=HTTPStatus.OK, headers=None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _send_json(self, obj, status=HTTPStatus.OK) -> None:
        self._send(json.dumps(obj).encode("utf-8"), "application/json", status)

    def _body(self, content_types: tuple[str, ...], limit: int, what: str) -> bytes:
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype not in content_types:
            raise _Refused(
                HTTPStatus.UNSUPPORTED_MEDIA_TYPE,
                f"{what} must be sent as {' or '.join(content_types)}, got {ctype or 'no type'}",
            )
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            raise _Refused(HTTPStatus.LENGTH_REQUIRED, f"{what}: a Content-Length is required")
        n = int(length)
        if n > limit:
            raise _Refused(
                HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                f"{what} is {n / 1024:.0f} KiB; the limit is {limit / 1024:.0f} KiB",
            )
        return self.rfile.read(n)

    def _json(self) -> dict:
        raw = self._body(("application/json",), MAX_JSON_BYTES, "the request")
        try:
            obj = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise _Refused(
                HTTPStatus.BAD_REQUEST, f"the request is not valid JSON ({err})"
            ) from None
        if not isinstance(obj, dict):
            raise _Refused(HTTPStatus.BAD_REQUEST, "the request must be a JSON object")
        return obj

    def _session(self, query) -> Session:
        return self.server.session(query.get("s"))

    # ------------------------------------------------------------------ routes

    def _static(self, path: str, query) -> None:
        name = path.removeprefix("/static/") if path != "/" else "index.html"
        if name not in _STATIC:
            raise _Refused(HTTPStatus.NOT_FOUND, f"no file {name}")
        body = resources.files("otsil.studio").joinpath("static", name).read_bytes()
        self._send(body, _STATIC[name])

    def _no_icon(self, path, query) -> None:
        self.send_response(HTTPStatus.NO_CONTENT)
        self.end_headers()

    def _new_session(self, path, query) -> None:
        self._json()
        token, s = self.server.new_session()
        h, w = s.shape
        self._send_json({
            "session": token, "width": w, "height": h, "name": s.name,
            "defaults": FollowOptions().to_json(), "strategies": list(STRATEGIES),
            "step_sizes": {name: FollowOptions(strategy=name).lr for name in STRATEGIES},
            "methods": list(WARP_METHODS),
        })  # fmt: skip

    def _mask(self, path, query) -> None:
        s = self._session(query)
        which = query.get("which", "edited")
        if which not in ("original", "edited"):
            raise _Refused(HTTPStatus.BAD_REQUEST, "which must be 'original' or 'edited'")
        self._send(png_bytes(s.original if which == "original" else s.edited), "image/png")

    def _shaded(self, path, query) -> None:
        import numpy as np

        from otsil.render import overlay_outline, shade

        s = self._session(query)
        img = overlay_outline(shade(s.mesh, s.camera), s.edited)
        self._send(png_bytes((np.clip(img, 0, 1) * 255).astype(np.uint8)), "image/png")

    def _handles(self, path, query) -> None:
        s = self._session(query)
        try:
            n = int(query.get("n", "16"))
            self._send_json({"handles": s.handles(n)})
        except ValueError as err:
            raise _Refused(HTTPStatus.BAD_REQUEST, str(err)) from None

    def _stats(self, s: Session) -> None:
        edited = s.edited
        self._send_json({
            "changed": int((edited ^ s.original).sum()), "foreground": int(edited.sum()),
            "edits": s.n_edits,
        })  # fmt: skip

    def _user(self, fn, *args):
        try:
            return fn(*args)
        except (ValueError, TypeError) as err:
            raise _Refused(HTTPStatus.BAD_REQUEST, " ".join(str(err).split())) from None

    def _pivot(self, path, query) -> None:
        s = self._session(query)
        self._send_json({"pivot": self._user(s.pivot, self._json().get("box"))})

    def _preview(self, path, query) -> None:
        s = self._session(query)
        self._send(png_bytes(self._user(s.compute, self._json())), "image/png")

    def _edit(self, path, query) -> None:
        s = self._session(query)
        self._user(s.apply, self._json())
        self._stats(s)

    def _undo(self, path, query) -> None:
        s = self._session(query)
        self._json()
        (s.reset if path.endswith("reset") else s.undo)()
        self._stats(s)

    def _upload(self, path, query) -> None:
        s = self._session(query)
        data = self._body(("image/png",), MAX_UPLOAD_BYTES, "the uploaded mask")
        self._user(lambda: s.set_mask(_decode_png(data, s.shape)))
        self._stats(s)

    def _follow(self, path, query) -> None:
        s = self._session(query)
        options = self._user(FollowOptions.from_json, self._json())
        try:
            self._user(s.follow, options)
        except Busy as err:
            raise _Refused(HTTPStatus.CONFLICT, str(err)) from None
        self._send_json({"started": True, "options": options.to_json()})

    def _stop(self, path, query) -> None:
        s = self._session(query)
        self._json()
        s.stop()
        self._send_json({"stopping": s.run is not None and not s.run.finished})

    def _events(self, path, query) -> None:
        s = self._session(query)
        run = s.run
        if run is None:
            raise _Refused(HTTPStatus.NOT_FOUND, "nothing is running; press Follow first")
        last = self.headers.get("Last-Event-ID", "")
        index = int(last) + 1 if last.isdigit() else 0  # a reconnect resumes where it left off
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        quiet = 0.0
        while not self.server.closing.is_set():
            events, finished = run.wait(index, _POLL_S)
            for name, data in events:
                self.wfile.write(
                    f"id: {index}\nevent: {name}\ndata: {json.dumps(data)}\n\n".encode()
                )
                index += 1
            quiet = 0.0 if events else quiet + _POLL_S
            if quiet >= _KEEPALIVE_S:
                self.wfile.write(b": keep-alive\n\n")
                quiet = 0.0
            self.wfile.flush()
            if finished and index >= len(run.events):
                break

    def _download(self, path, query) -> None:
        s = self._session(query)
        name = path.rsplit("/", 1)[-1]
        try:
            if name == "mask.png":
                body, ctype = png_bytes(s.edited), "image/png"
            elif s.run is None:
                raise LookupError("nothing has run yet; press Follow first")
            elif name == "final.obj":
                body, ctype = s.run.obj_bytes(), "model/obj"
            else:
                body, ctype = s.run.gif_bytes(), "image/gif"
        except LookupError as err:
            raise _Refused(HTTPStatus.CONFLICT, str(err)) from None
        stem = re.sub(r"[^A-Za-z0-9_.-]", "_", s.name)
        disposition = f'attachment; filename="{stem}-{name}"'
        self._send(body, ctype, headers={"Content-Disposition": disposition})


_ROUTES = {
    ("GET", "/"): _Handler._static,
    ("GET", "/favicon.ico"): _Handler._no_icon,
    ("POST", "/api/session"): _Handler._new_session,
    ("GET", "/api/mask.png"): _Handler._mask,
    ("GET", "/api/shaded.png"): _Handler._shaded,
    ("GET", "/api/handles"): _Handler._handles,
    ("POST", "/api/pivot"): _Handler._pivot,
    ("POST", "/api/preview"): _Handler._preview,
    ("POST", "/api/edit"): _Handler._edit,
    ("POST", "/api/undo"): _Handler._undo,
    ("POST", "/api/reset"): _Handler._undo,
    ("POST", "/api/upload"): _Handler._upload,
    ("POST", "/api/follow"): _Handler._follow,
    ("POST", "/api/stop"): _Handler._stop,
    ("GET", "/api/events"): _Handler._events,
    ("GET", "/api/download/mask.png"): _Handler._download,
    ("GET", "/api/download/final.obj"): _Handler._download,
    ("GET", "/api/download/animation.gif"): _Handler._download,
}


def _decode_png(data: bytes, shape: tuple[int, int]):
    """An uploaded PNG as a bool mask, checked for type and size before it is decoded."""
    from PIL import Image, UnidentifiedImageError

    from otsil.io import read_mask

    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ValueError("the uploaded file is not a PNG image; save the mask as PNG")
    try:
        with Image.open(io.BytesIO(data)) as img:  # reads the header only
            w, h = img.size
    except (UnidentifiedImageError, OSError, SyntaxError) as err:
        raise ValueError(f"the uploaded PNG cannot be read ({err}); is it corrupt?") from None
    if (h, w) != tuple(shape):
        raise ValueError(
            f"the uploaded mask is {w}x{h} pixels, the studio works at {shape[1]}x{shape[0]}; "
            f"render the mesh at that size (otsil render --res {shape[1]}) and edit that"
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "upload.png"
        path.write_bytes(data)
        return read_mask(path)


def make_server(
    mesh: Mesh, resolution: int = 256, host: str = "127.0.0.1", port: int = 0, name: str = "mesh"
) -> StudioServer:
    """A :class:`StudioServer` listening on ``host:port`` (call ``serve_forever`` to run it)."""
    return StudioServer((host, port), mesh, resolution, name)


def serve(server: StudioServer, out=sys.stdout) -> None:
    """Serve until Ctrl-C, then stop every run and close."""
    print(f"otsil studio: open {server.url} (Ctrl-C quits)", file=out, flush=True)
    try:
        server.serve_forever(poll_interval=0.25)
    except KeyboardInterrupt:
        print("otsil studio: closing", file=out, flush=True)
    finally:
        server.server_close()
