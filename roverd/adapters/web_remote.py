"""The phone remote: the page over HTTP and the websocket on one port (websockets' asyncio server).

Security: every request needs the pairing token (`?token=` or the cookie set after the first
valid request), compared in constant time; a websocket handshake also needs an acceptable
Origin. The adapter only moves text: each websocket message is parsed with
`parse_client_message` and handed (or the ErrorReply for a bad one) to the runtime's
RemoteHub, which holds the one policy of every remote (driver, rate limits, dead-man:
roverd.core.remote_session) and hands back the replies for this page's clients.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import hmac
import itertools
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from http.cookies import CookieError, SimpleCookie
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from roverd.adapters.connection_caps import ConnectionCaps as ConnectionCaps
from roverd.adapters.settings import RemoteConfig
from roverd.core.remote import (
    CasesMessage,
    FrameNotice,
    RoleMessage,
    ServerMessage,
)
from roverd.core.remote_codec import encode, encode_status, parse_client_message
from roverd.errors import ConfigError
from roverd.ports import Clock, MonotonicClock, RemoteHub

log = logging.getLogger(__name__)
# A paired connection must finish its HTTP request and websocket handshake this fast (one
# without the token has `unpaired_deadline_s`, and may be evicted for a paired one sooner).
OPEN_TIMEOUT_S = 5.0
READ_SLICE_S = 0.002
"""One client's messages are handled for at most this long (CPU time) before the loop runs
the others: a flooding client cannot delay another client's STOP or ping."""

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
"""The static files of the phone page."""

COOKIE_NAME = "roverd_token"
FRAME_SLACK = 0.8
"""A frame may come this share of a period early: a camera at exactly `frame_rate` with jitter
must not lose every other frame."""
TOKEN_REPLACED_CODE = 4401
"""The close code of a page whose pairing token was replaced (`roverd token --rotate`)."""
TOKEN_REPLACED_REASON = "the pairing token was replaced: open the new pairing URL"
WS_PATH = "/ws"
ACTIONS_PATH = "/actions"
"""GET: the actions this daemon offers the page, `{"actions": [names]}` (the token needed)."""
ACTION_PREFIX = "/action/"
"""POST /action/<name>: run one (token and Origin as for the websocket; 204, 404 if none)."""

_CONTENT_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
    ".ico": "image/x-icon",
    ".webmanifest": "application/manifest+json",
}
_PUBLIC_FILES = {"/": "index.html"}
_OPEN_FILES = frozenset({"favicon.ico"})
"""Served without the token: the browser asks for the icon on the pairing page too."""
_PAIRING_PAGE = "pairing.html"
_CSP = (
    "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; "
    "style-src 'self' 'unsafe-inline'; frame-ancestors 'none'"
)


def token_matches(given: str | None, token: str) -> bool:
    """Constant-time comparison of a presented token with the real one."""
    if not given:
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), token.encode("utf-8"))


def presented_token(request: Request) -> tuple[str | None, bool]:
    """The token a request carries and whether it came in the query (then a cookie is set)."""
    query = parse_qs(urlsplit(request.path).query)
    values = query.get("token")
    if values:
        return values[0], True
    header = request.headers.get("Cookie")
    if header:
        cookie = SimpleCookie()
        with contextlib.suppress(CookieError):
            cookie.load(header)
        morsel = cookie.get(COOKIE_NAME)
        if morsel is not None:
            return morsel.value, False
    return None, False


def origin_allowed(origin: str | None, host: str | None, allowed: tuple[str, ...]) -> bool:
    """True when the Origin is this server itself (`http://<Host>`) or listed in the config.

    A request without Origin comes from a non-browser client (no cross-site risk); it still
    needs the token.
    """
    if origin is None:
        return True
    origin = origin.rstrip("/").lower()
    if origin in (o.rstrip("/").lower() for o in allowed):
        return True
    if host is None:
        return False
    return origin in (f"http://{host.lower()}", f"https://{host.lower()}")


@dataclass(eq=False)
class _Client:
    """One connected page: its socket, newest-only outboxes and counters."""

    id: str
    ws: ServerConnection
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    status: dict[str, object] | None = None
    cases: str | None = None  # the newest case list asked for (up to ~0.5 MB: one at a time)
    frame: bytes | None = None
    frame_seq: int = 0
    frame_camera: int = -1  # the camera frame the JPEG shows
    notices: list[str] = field(default_factory=list)
    frame_in_flight: bool = False
    frames_sent: int = 0
    frames_dropped: int = 0
    token: str = ""
    """The pairing token this page connected with: once the token is replaced it is closed."""


class WebRemote:
    """Serve the phone page and its websocket until cancelled; see roverd.ports.RemoteChannel."""

    def __init__(
        self,
        config: RemoteConfig,
        token: str | Callable[[], str],
        web_dir: Path = WEB_DIR,
        clock: Clock | None = None,
    ) -> None:
        self.config = config
        self._current_token: Callable[[], str] = token if callable(token) else lambda: token
        """The pairing token now: asked at every request, so a token replaced while the daemon
        runs takes effect at once (the app's `TokenFile` re-reads its file)."""
        self.web_dir = web_dir
        self._clock = clock or MonotonicClock()
        self.caps = ConnectionCaps(
            config.max_connections,
            config.max_connections_per_address,
            config.max_unpaired_per_address,
            config.unpaired_deadline_s,
            self._clock,
        )
        self.clients: dict[str, _Client] = {}
        self.ready = asyncio.Event()
        self.port: int | None = None
        self._ids = itertools.count(1)
        self._status: dict[str, object] = {}
        self._frame_seq = 0
        self._last_frame_at: float | None = None
        self._hub: RemoteHub | None = None
        self._files = self._load_files()
        self.actions: dict[str, Callable[[], object]] = {}
        """What the page may ask for besides the websocket's messages, by name (the daemon
        offers `put-back` in --sim: the simulated rover back at its start)."""

    # ------------------------------------------------------------------ runtime side

    async def run(self, hub: RemoteHub) -> None:
        """Listen on the configured host and port, every page a client of `hub`; until cancelled."""
        self._hub = hub
        server: Server
        async with contextlib.AsyncExitStack() as stack:
            try:
                server = await stack.enter_async_context(self._serve())
            except OSError as error:
                if error.errno != errno.EADDRINUSE:
                    raise
                raise ConfigError(
                    f"remote.port {self.config.port} on {self.config.host or 'every address'} "
                    "is already in use (another roverd?); stop what holds it or choose another "
                    "port (0 picks a free one)"
                ) from None
            sockets = list(server.sockets)
            self.port = int(sockets[0].getsockname()[1]) if sockets else self.config.port
            self.ready.set()
            log.info("phone remote listening on %s:%s", self.config.host, self.port)
            try:
                await asyncio.Event().wait()  # serve until cancelled
            finally:
                self.ready.clear()

    def _serve(self) -> Server:
        """The websockets server of the page and its websocket (listening once entered)."""
        return serve(
            self._handle,
            self.config.host,
            self.config.port,
            process_request=self._process_request,
            create_connection=self.caps.connection_class(),
            open_timeout=OPEN_TIMEOUT_S,
            max_size=self.config.max_message_bytes,
            max_queue=4,
            write_limit=2**16,
            compression=None,
            ping_interval=5,
            ping_timeout=10,
            close_timeout=2,
            server_header="roverd",
        )

    def publish_status(self, status: dict[str, object]) -> None:
        """Queue `status` for every client (a newer status replaces one not yet sent)."""
        self._status = dict(status)
        for client in self.clients.values():
            client.status = self._status
            client.wake.set()

    def publish_frame(self, jpeg: bytes, camera: int = -1) -> None:
        """Offer a JPEG to every client; one still sending the last frame skips this one."""
        now = self._clock.now()
        if (
            self._last_frame_at is not None
            and now - self._last_frame_at < FRAME_SLACK / self.config.frame_rate
        ):
            return
        self._last_frame_at = now
        self._frame_seq += 1
        for client in self.clients.values():
            if client.frame is not None:
                client.frames_dropped += 1
            client.frame = jpeg
            client.frame_seq = self._frame_seq
            client.frame_camera = camera
            client.wake.set()

    # ------------------------------------------------------------------ HTTP

    def _load_files(self) -> dict[str, tuple[bytes, str]]:
        files: dict[str, tuple[bytes, str]] = {}
        if not self.web_dir.is_dir():
            return files
        for path in sorted(self.web_dir.iterdir()):
            kind = _CONTENT_TYPES.get(path.suffix)
            if path.is_file() and kind is not None:
                files[path.name] = (path.read_bytes(), kind)
        return files

    def _file_response(self, connection: ServerConnection, status: HTTPStatus, name: str) -> Response:
        body, kind = self._files.get(name, (f"{name} is missing".encode(), "text/plain"))
        response = connection.respond(status, "")
        response.body = body
        headers = response.headers
        del headers["Content-Length"], headers["Content-Type"]
        headers["Content-Length"] = str(len(body))
        headers["Content-Type"] = kind
        headers["Cache-Control"] = "no-store"
        headers["X-Content-Type-Options"] = "nosniff"
        headers["Referrer-Policy"] = "no-referrer"
        headers["Content-Security-Policy"] = _CSP
        return response

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        method = getattr(request, "method", "GET")
        if method == "POST" and urlsplit(request.path).path.startswith(ACTION_PREFIX):
            return self._action(connection, request)
        if method not in ("GET", "HEAD"):
            refused = connection.respond(HTTPStatus.METHOD_NOT_ALLOWED, "only GET and HEAD are served\n")
            refused.headers["Allow"] = "GET, HEAD"
            return refused
        response = self._route(connection, request)
        if method == "HEAD" and response is not None:
            response.body = b""  # the headers (Content-Length included) as for GET, no body
        return response

    def _action(self, connection: ServerConnection, request: Request) -> Response:
        """POST /action/<name>: the token, an acceptable Origin (no other site can), a name
        offered; then the action runs on the loop and the answer is 204."""
        given, _ = presented_token(request)
        if not token_matches(given, self._current_token()):
            return connection.respond(HTTPStatus.UNAUTHORIZED, "pairing token required\n")
        self.caps.pair_connection(connection)
        origin = request.headers.get("Origin")
        if not origin_allowed(origin, request.headers.get("Host"), self.config.allowed_origins):
            log.warning("refused action from origin %r", origin)
            return connection.respond(HTTPStatus.FORBIDDEN, f"origin {origin} not allowed\n")
        name = urlsplit(request.path).path.removeprefix(ACTION_PREFIX)
        action = self.actions.get(name)
        if action is None:
            offered = ", ".join(sorted(self.actions)) or "none"
            return connection.respond(HTTPStatus.NOT_FOUND, f"no action {name!r} (offered: {offered})\n")
        action()
        return connection.respond(HTTPStatus.NO_CONTENT, "")

    def _route(self, connection: ServerConnection, request: Request) -> Response | None:
        token = self._current_token()
        given, in_query = presented_token(request)
        valid = token_matches(given, token)
        if valid:
            self.caps.pair_connection(connection)
        path = urlsplit(request.path).path
        upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        if upgrade:
            if not valid:
                return connection.respond(HTTPStatus.UNAUTHORIZED, "pairing token required\n")
            if path != WS_PATH:
                return connection.respond(HTTPStatus.NOT_FOUND, f"the websocket is at {WS_PATH}\n")
            origin = request.headers.get("Origin")
            if not origin_allowed(origin, request.headers.get("Host"), self.config.allowed_origins):
                log.warning("refused websocket from origin %r", origin)
                return connection.respond(HTTPStatus.FORBIDDEN, f"origin {origin} not allowed\n")
            return None
        name = _PUBLIC_FILES.get(path, path.lstrip("/"))
        if name in _OPEN_FILES and name in self._files:
            return self._file_response(connection, HTTPStatus.OK, name)
        if not valid:
            return self._file_response(connection, HTTPStatus.UNAUTHORIZED, _PAIRING_PAGE)
        if path == ACTIONS_PATH:
            offered = connection.respond(HTTPStatus.OK, json.dumps({"actions": sorted(self.actions)}))
            del offered.headers["Content-Type"]  # Headers add, never replace
            offered.headers["Content-Type"] = "application/json"
            offered.headers["Cache-Control"] = "no-store"
            return offered
        if "/" in name or name == _PAIRING_PAGE or name not in self._files:
            return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
        response = self._file_response(connection, HTTPStatus.OK, name)
        if in_query:
            response.headers["Set-Cookie"] = (
                f"{COOKIE_NAME}={token}; Path=/; HttpOnly; SameSite=Strict; Max-Age=31536000"
            )
        return response

    # ------------------------------------------------------------------ websocket

    async def _handle(self, ws: ServerConnection) -> None:
        hub = self._hub
        assert hub is not None, "run() sets the hub before the server accepts"
        client = _Client(id=f"web-{next(self._ids)}", ws=ws, token=self._current_token())
        self.clients[client.id] = client
        client.status = self._status
        hub.connect(client.id, lambda message: self._deliver(client, message))
        self._announce_roles()
        sender = asyncio.create_task(self._send_loop(client, hub), name=f"{client.id}-send")
        try:
            slice_started = time.perf_counter()
            async for raw in ws:
                hub.receive(client.id, parse_client_message(raw, self.config.max_message_bytes))
                # The per-client budget: messages already buffered are read without the loop
                # running anything else, so a client that keeps sending yields every slice.
                if time.perf_counter() - slice_started > READ_SLICE_S:
                    await asyncio.sleep(0)
                    slice_started = time.perf_counter()
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
            del self.clients[client.id]
            hub.disconnect(client.id)
            self._announce_roles()

    def _deliver(self, client: _Client, message: ServerMessage) -> None:
        """A reply of the hub for this page (bounded: a client that never reads loses replies;
        a case list replaces one not sent yet, as a status does)."""
        if isinstance(message, CasesMessage):
            client.cases = encode(message)
        elif len(client.notices) < 32:
            client.notices.append(encode(message))
        client.wake.set()
        if isinstance(message, RoleMessage):
            self._announce_roles()  # the driver changed: has_driver and roles in every status

    def _announce_roles(self) -> None:
        """Everyone's status shows the new driver / client count soon."""
        for client in self.clients.values():
            client.status = self._status
            client.wake.set()

    async def _send_loop(self, client: _Client, hub: RemoteHub) -> None:
        ws = client.ws
        try:
            while True:
                await client.wake.wait()
                client.wake.clear()
                if self._current_token() != client.token:
                    log.info("pairing token replaced: closing %s, which must pair again", client.id)
                    await ws.close(TOKEN_REPLACED_CODE, TOKEN_REPLACED_REASON)
                    return
                while client.notices:
                    await ws.send(client.notices.pop(0))
                if client.cases is not None:
                    cases, client.cases = client.cases, None
                    await ws.send(cases)
                if client.status is not None:
                    status, client.status = client.status, None
                    await ws.send(
                        encode_status(
                            status,
                            role=hub.role(client.id),
                            has_driver=hub.driver is not None,
                            clients=len(hub.clients),
                        )
                    )
                if client.frame is not None:
                    jpeg, client.frame = client.frame, None
                    client.frame_in_flight = True
                    await ws.send(encode(FrameNotice(seq=client.frame_seq, size=len(jpeg),
                                                  camera=client.frame_camera)))
                    await ws.send(jpeg)
                    client.frame_in_flight = False
                    client.frames_sent += 1
        except ConnectionClosed:
            return


def encode_jpeg(image_bgr: object, quality: int) -> bytes:
    """A BGR frame as JPEG bytes at `quality` (the runtime calls this before publish_frame)."""
    import cv2
    import numpy as np

    ok, data = cv2.imencode(".jpg", np.asarray(image_bgr), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        from roverd.errors import InputError

        raise InputError("cannot encode the frame as JPEG: expected an H x W x 3 uint8 image")
    return bytes(data.tobytes())
