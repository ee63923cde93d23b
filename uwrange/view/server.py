"""The local web server of ``uwrange view``: standard library only, a token on every request.

Security, as Jupyter does it: the server binds 127.0.0.1 unless told otherwise, and every
request must carry the random token of this run (``?token=...`` in the URL the command
prints, or an ``Authorization: token ...`` / ``X-Uwrange-Token`` header, which is what the
page's own requests use), so another local user, or a web page open in the same browser,
cannot call it. A ``Host`` header naming another host is refused as well (DNS rebinding).
No part of a request reaches the file system: the page's own files come from a fixed table
of the package's ``static/`` folder, and images are asked for by frame position and side.

Every failure is a JSON body ``{"error": "..."}`` with a 4xx status (bad input) or 500 (a bug,
reported by its type, never a traceback).

Routes (all behind the token)::

    GET    /                      the page
    GET    /static/<name>         the page's script and style (fixed table)
    GET    /api/info              frames, image size, files, working range, store
    GET    /api/frame/<i>/<side>  frame position i, left or right, as PNG
    GET    /api/epipolar?frame=i&u=..&v=..   the epipolar curve in the right image
    GET    /api/measurements      the list
    POST   /api/measure           {"frame": i, "left": [[u, v], ...], "right": [..|null],
                                   "label": "..."}: one point or a length, saved
    POST   /api/target            {"frame": i, "at": [u, v]}: the target there (the pipeline's
                                   --target-at), its outline; not saved
    PATCH  /api/measurements/<id> {"label": "..."} or {"right": [...]}: relabel or re-measure
    DELETE /api/measurements/<id>
"""

from __future__ import annotations

import hmac
import json
import math
import secrets
import sys
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from uwrange.errors import NoTargetError, UwrangeError
from uwrange.view.session import SessionStopping

__all__ = ["ViewServer", "STATIC_FILES", "TOKEN_HEADER"]

#: The page's files: request name -> (file in ``uwrange/view/static``, content type).
STATIC_FILES = {
    "app.js": ("app.js", "text/javascript; charset=utf-8"),
    "style.css": ("style.css", "text/css; charset=utf-8"),
}
#: The header the page sends the token in.
TOKEN_HEADER = "X-Uwrange-Token"
#: Largest request body accepted, bytes (a measurement is a few hundred).
MAX_BODY_BYTES = 64 * 1024
_LOOPBACK = {"127.0.0.1", "localhost", "::1"}


class RequestError(Exception):
    """A request refused with ``status`` and a one-line message."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def _static(name: str) -> bytes:
    return resources.files("uwrange.view").joinpath("static", name).read_bytes()


def _plain(value):
    """NaN and infinities as null, so the body is strict JSON (``JSON.parse`` rejects NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


class ViewServer(ThreadingHTTPServer):
    """A threading HTTP server bound to one :class:`~uwrange.view.session.ViewSession`.

    Parameters
    ----------
    session : ViewSession
    host : str, optional
        Address to bind; ``127.0.0.1`` (this machine only) by default.
    port : int, optional
        0 picks a free port.
    token : str or None, optional
        The secret every request must carry; a fresh ``secrets.token_urlsafe(32)`` by default.

    Attributes
    ----------
    token : str
    url : str
        The page's address with the token, for the user to open.
    """

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, session, *, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None) -> None:
        self.session = session
        self.token = token or secrets.token_urlsafe(32)
        self.bound_host = host
        super().__init__((host, port), _Handler)
        self.port = self.server_address[1]
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.port}/?token={self.token}"
        self._page = _static("index.html").replace(b"{{TOKEN}}", self.token.encode("ascii"))

    def allowed_host(self, host_header: str | None) -> bool:
        """True for a ``Host`` header of this server (any name when bound beyond loopback)."""
        if self.bound_host not in _LOOPBACK:
            return True
        if not host_header:
            return False
        name = host_header.rsplit(":", 1)[0] if not host_header.endswith("]") else host_header
        return name.strip("[]").lower() in _LOOPBACK

    def serve_in_thread(self) -> threading.Thread:
        """Serve in a daemon thread (tests, the latency bench); stop with :meth:`shutdown`."""
        thread = threading.Thread(target=self.serve_forever, name="uwrange-view", daemon=True)
        thread.start()
        return thread


class _Handler(BaseHTTPRequestHandler):
    server: ViewServer
    protocol_version = "HTTP/1.1"
    server_version = "uwrange-view"
    sys_version = ""

    # ------------------------------------------------------------------ plumbing
    def log_message(self, format, *args):  # noqa: A002 - the base class's name
        """Quiet: the URLs carry the token, and the terminal is the user's."""

    def _send(self, status: int, body: bytes, content_type: str,
              timing_ms: dict | None = None) -> None:
        self.send_response(status)
        if timing_ms:  # where a measurement's time went, for the page's latency report
            self.send_header("Server-Timing", ", ".join(
                f"{name};dur={ms:.1f}" for name, ms in timing_ms.items()))
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        if status >= 400:  # an unread body must not be taken for the next request
            self.close_connection = True
            self.send_header("Connection", "close")
        if content_type.startswith("text/html"):
            self.send_header("Content-Security-Policy",
                             "default-src 'self'; img-src 'self' blob: data:; frame-ancestors 'none'")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, doc, timing_ms: dict | None = None) -> None:
        body = json.dumps(_plain(doc), allow_nan=False).encode("utf-8")
        self._send(status, body, "application/json", timing_ms)

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": message, "status": status})

    def send_error(self, code, message=None, explain=None):
        """The base class's own refusals (malformed request line, unknown method) as JSON."""
        self.close_connection = True
        text = message or HTTPStatus(code).phrase
        try:
            self._error(int(code), f"expected an HTTP request of the page, got one refused: {text}")
        except OSError:
            pass

    def _check_token(self, query: dict) -> None:
        if not self.server.allowed_host(self.headers.get("Host")):
            raise RequestError(HTTPStatus.FORBIDDEN, f"expected a Host of this machine, got "
                                                     f"{self.headers.get('Host')!r}")
        given = None
        auth = self.headers.get("Authorization", "")
        if auth.lower().startswith("token "):
            given = auth[6:].strip()
        given = given or self.headers.get(TOKEN_HEADER) or (query.get("token") or [None])[0]
        if not given:
            raise RequestError(HTTPStatus.FORBIDDEN, "expected the token of this run (open the "
                                                     "URL that uwrange view printed), got none")
        if not hmac.compare_digest(given.encode("utf-8", "replace"),
                                   self.server.token.encode("ascii")):
            raise RequestError(HTTPStatus.FORBIDDEN, "expected the token of this run (open the "
                                                     "URL that uwrange view printed), got "
                                                     "another one")

    def _body(self) -> dict:
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            raise RequestError(HTTPStatus.BAD_REQUEST, "expected a numeric Content-Length, got "
                               f"{self.headers.get('Content-Length')!r}") from None
        if length > MAX_BODY_BYTES:
            raise RequestError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                               f"expected a body of at most {MAX_BODY_BYTES} bytes, got {length}")
        raw = self.rfile.read(length) if length > 0 else b""
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST,
                               f"expected a JSON object in the body, got invalid JSON ({exc})"
                               ) from None
        if not isinstance(doc, dict):
            raise RequestError(HTTPStatus.BAD_REQUEST, f"expected a JSON object in the body, "
                                                       f"got {type(doc).__name__}")
        return doc

    def _dispatch(self, method: str) -> None:
        try:
            url = urlsplit(self.path)
            query = parse_qs(url.query)
            self._check_token(query)
            parts = [p for p in url.path.split("/") if p]
            route = getattr(self, f"_{method.lower()}_route")
            with self.server.session.working():
                route(parts, query)
        except SessionStopping as exc:
            self.close_connection = True
            self._error(HTTPStatus.SERVICE_UNAVAILABLE, f"expected a running viewer, got {exc} "
                                                         "(Ctrl-C): start uwrange view again")
        except RequestError as exc:
            self._error(exc.status, str(exc))
        except NoTargetError as exc:  # a measurement that could not be made: its reason
            self._error(HTTPStatus.UNPROCESSABLE_ENTITY, str(exc))
        except UwrangeError as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))
        except (BrokenPipeError, ConnectionResetError):  # the page went away mid-answer
            self.close_connection = True
        except Exception as exc:  # a bug: its type and message, never a traceback
            message = " ".join(f"internal error: {type(exc).__name__}: {exc}".split())
            print(f"uwrange view: {message}", file=sys.stderr)
            try:
                self._error(HTTPStatus.INTERNAL_SERVER_ERROR, message)
            except OSError:
                self.close_connection = True

    def do_GET(self):  # noqa: N802 - the base class's names
        self._dispatch("GET")

    def do_HEAD(self):  # noqa: N802
        self._dispatch("GET")

    def do_POST(self):  # noqa: N802
        self._dispatch("POST")

    def do_PATCH(self):  # noqa: N802
        self._dispatch("PATCH")

    def do_DELETE(self):  # noqa: N802
        self._dispatch("DELETE")

    def do_PUT(self):  # noqa: N802
        self._dispatch("PUT")

    def do_OPTIONS(self):  # noqa: N802 - no CORS: another origin's pre-flight is refused
        self._dispatch("OPTIONS")

    # ------------------------------------------------------------------ routes
    @staticmethod
    def _not_found(parts: list[str]) -> RequestError:
        return RequestError(HTTPStatus.NOT_FOUND, f"expected one of the page's addresses, got "
                                                  f"/{'/'.join(parts)}")

    def _get_route(self, parts: list[str], query: dict) -> None:
        session = self.server.session
        if not parts:
            self._send(HTTPStatus.OK, self.server._page, "text/html; charset=utf-8")
        elif len(parts) == 2 and parts[0] == "static":
            if parts[1] not in STATIC_FILES:
                raise RequestError(HTTPStatus.NOT_FOUND, f"expected one of the page's files "
                                   f"{sorted(STATIC_FILES)}, got {parts[1]!r}")
            name, content_type = STATIC_FILES[parts[1]]
            self._send(HTTPStatus.OK, _static(name), content_type)
        elif parts == ["api", "info"]:
            self._json(HTTPStatus.OK, session.info())
        elif len(parts) == 4 and parts[:2] == ["api", "frame"]:
            position = _integer(parts[2], "frame position", HTTPStatus.NOT_FOUND)
            side = parts[3].removesuffix(".png")
            if side not in ("left", "right"):
                raise RequestError(HTTPStatus.NOT_FOUND, f"expected the side left or right, "
                                                         f"got {side!r}")
            self._frame_position(position)
            self._send(HTTPStatus.OK, session.frame_png(position, side), "image/png")
        elif parts == ["api", "epipolar"]:
            position = _integer(_one(query, "frame"), "frame")
            self._frame_position(position)
            uv = (_number(_one(query, "u"), "u"), _number(_one(query, "v"), "v"))
            self._json(HTTPStatus.OK, session.epipolar(position, uv))
        elif parts == ["api", "measurements"]:
            self._json(HTTPStatus.OK, {"measurements": session.measurements()})
        else:
            raise self._not_found(parts)

    def _frame_position(self, position: int) -> None:
        count = len(self.server.session.frame_indices)
        if not 0 <= position < count:
            raise RequestError(HTTPStatus.NOT_FOUND, f"expected a frame position 0..{count - 1}, "
                                                     f"got {position}")

    def _post_route(self, parts: list[str], query: dict) -> None:
        if parts == ["api", "target"]:
            doc = self._body()
            position = _integer(doc.get("frame", 0), "frame", text=False)
            self._frame_position(position)
            started = time.perf_counter()
            found = self.server.session.target(position, doc.get("at"))
            self._json(HTTPStatus.OK, found,
                       {"target": 1000 * (time.perf_counter() - started)})
            return
        if parts != ["api", "measure"]:
            raise self._not_found(parts)
        doc = self._body()
        position = _integer(doc.get("frame", 0), "frame", text=False)
        self._frame_position(position)
        started = time.perf_counter()
        record = self.server.session.measure(position, doc.get("left"), doc.get("right"),
                                             label=_label(doc.get("label")))
        timing = dict(record.pop("timing_ms"))
        timing["request"] = 1000 * (time.perf_counter() - started)
        self._json(HTTPStatus.OK, record, timing)

    def _measurement_id(self, parts: list[str]) -> int:
        if len(parts) != 3 or parts[:2] != ["api", "measurements"]:
            raise self._not_found(parts)
        ident = _integer(parts[2], "measurement id", HTTPStatus.NOT_FOUND)
        if ident not in {r["id"] for r in self.server.session.measurements()}:
            raise RequestError(HTTPStatus.NOT_FOUND, f"expected the id of a measurement in the "
                                                     f"list, got {ident}")
        return ident

    def _patch_route(self, parts: list[str], query: dict) -> None:
        ident = self._measurement_id(parts)
        doc = self._body()
        unknown = set(doc) - {"label", "right"}
        if unknown or not doc:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"expected 'label' and/or 'right', got "
                                                       f"{sorted(doc) or 'nothing'}")
        record = self.server.session.update(
            ident, label=_label(doc["label"]) if "label" in doc else None,
            right=doc.get("right"), relabel="label" in doc, remeasure="right" in doc)
        self._json(HTTPStatus.OK, record)

    def _delete_route(self, parts: list[str], query: dict) -> None:
        ident = self._measurement_id(parts)
        self.server.session.delete(ident)
        self._json(HTTPStatus.OK, {"deleted": ident})

    def _put_route(self, parts: list[str], query: dict) -> None:
        raise RequestError(HTTPStatus.METHOD_NOT_ALLOWED, "expected GET, POST, PATCH or DELETE, "
                                                          "got PUT")

    def _options_route(self, parts: list[str], query: dict) -> None:
        raise RequestError(HTTPStatus.METHOD_NOT_ALLOWED, "expected GET, POST, PATCH or DELETE, "
                                                          "got OPTIONS")


def _one(query: dict, name: str) -> str:
    values = query.get(name)
    if not values:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"expected the query parameter {name!r}, "
                                                   "got none")
    return values[0]


def _integer(value, what: str, status: int = HTTPStatus.BAD_REQUEST, *, text: bool = True) -> int:
    """An integer from JSON (``text`` False) or from the URL's digits."""
    if isinstance(value, bool):
        raise RequestError(status, f"expected {what} as an integer, got {value!r}")
    if isinstance(value, int):
        return value
    if text and isinstance(value, str) and value.isascii() and value.isdigit():
        return int(value)
    raise RequestError(status, f"expected {what} as an integer, got {value!r}")


def _number(value: str, what: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"expected {what} as a number, got "
                                                   f"{value!r}") from None
    if not math.isfinite(number):
        raise RequestError(HTTPStatus.BAD_REQUEST, f"expected {what} finite, got {value!r}")
    return number


def _label(value) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str):
        raise RequestError(HTTPStatus.BAD_REQUEST, f"expected the label as text, got "
                                                   f"{type(value).__name__}")
    text = " ".join(value.split())
    if len(text) > 200:
        raise RequestError(HTTPStatus.BAD_REQUEST, f"expected a label of at most 200 "
                                                   f"characters, got {len(text)}")
    return text or None
