"""Where the browser app listens: address checks and the token gate for non-loopback hosts.

viser has no hook to authenticate a browser (its HTTP handler and websocket handshake are
closures inside ``viser.infra``), and it binds any ``--host``. So mapweave checks the address
itself, before viser starts (:func:`listen_address`): an unresolvable host, an address of
another machine or a taken port is an :class:`InputError` at once, instead of viser's silent
walk over the next 1000 ports (which never ends for a bad host).

For a host other than loopback, viser listens on 127.0.0.1 only and a :class:`TokenGate`
listens on the requested address: it forwards HTTP and websocket traffic to viser only for
URLs under ``/<token>/`` (the URL ``mapweave ui`` prints) or requests that carry the cookie
set by such a URL, and answers everything else 403. viser's client opens its websocket at the
page URL without the query, so the path carries the token to the handshake too.
"""

from __future__ import annotations

import asyncio
import errno
import hmac
import http.client
import ipaddress
import logging
import re
import secrets
import socket
import threading
from dataclasses import dataclass

from mapweave.errors import InputError

log = logging.getLogger(__name__)

COOKIE = "mapweave_ui_token"
#: viser's websocket message limit (client.get_render() and large clouds); the gate keeps it.
MAX_MESSAGE = 50 * 1024 * 1024


@dataclass(frozen=True)
class ListenAddress:
    """A checked ``--host``/``--port``: its bindable addresses; ``loopback`` if all are."""

    host: str
    port: int
    addresses: tuple[tuple, ...]  # (family, sockaddr) per bindable address
    loopback: bool
    #: What to give a server to bind: ``host``, or the first address when ``host`` also
    #: resolves to an address this machine lacks (``localhost`` -> ::1 without IPv6).
    bind_host: str = ""


def listen_address(host: str, port: int) -> ListenAddress:
    """Resolve ``host`` and check that this machine can listen on ``port`` there.

    Guarantees: returns only if the resolved addresses could be bound (then released) on
    ``port`` (one this machine does not have is left out when another binds); otherwise
    raises InputError naming ``--host`` or ``--port`` and the reason. Port 0 = any free port.
    """
    if not 0 <= port <= 65535:
        raise InputError(f"port must be in 0..65535, got {port}", field="--port")
    if re.fullmatch(r"[0-9.]+", host) and not _is_ip(host):
        raise InputError(f"{host!r} is not an IPv4 address", field="--host")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as e:
        raise InputError(f"cannot resolve host {host!r} ({e})", field="--host") from None
    resolved = list(dict.fromkeys((fam, addr) for fam, _, _, _, addr in infos))
    addresses, missing = [], None
    for family, addr in resolved:
        try:
            bind_socket(family, addr, host, port).close()
        except InputError as e:
            if e.field != "--host":  # port in use, no permission: wrong everywhere
                raise
            missing = e
            continue
        addresses.append((family, addr))
    if not addresses:
        raise missing
    loopback = all(ipaddress.ip_address(a[0].split("%")[0]).is_loopback for _, a in addresses)
    bind_host = host if missing is None else addresses[0][1][0]
    return ListenAddress(host, port, tuple(addresses), loopback, bind_host)


def bind_socket(family: int, addr: tuple, host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``addr`` (as a server binds it: SO_REUSEADDR), or an InputError."""
    s = socket.socket(family, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(addr)
    except OSError as e:
        s.close()
        raise _bind_error(e, host, port) from None
    return s


def _bind_error(e: OSError, host: str, port: int) -> InputError:
    if e.errno == errno.EADDRINUSE:
        return InputError(
            f"port {port} on {host} is already in use; choose another with --port "
            "(0 = any free port)",
            field="--port",
        )
    if e.errno == errno.EACCES:
        return InputError(
            f"no permission to listen on port {port} (ports below 1024 need root)",
            field="--port",
        )
    if e.errno == errno.EADDRNOTAVAIL:
        return InputError(
            f"{host} is not an address of this machine (use 127.0.0.1, 0.0.0.0 for every "
            "interface, or one of this machine's addresses)",
            field="--host",
        )
    return InputError(f"cannot listen on {host} port {port}: {e.strerror}", field="--host")


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def url_host(host: str) -> str:
    """The host part of a URL a browser can open: this machine's name for 0.0.0.0 / ::."""
    if host in ("0.0.0.0", "::", ""):
        host = socket.gethostname()
    return f"[{host}]" if ":" in host else host


def new_token() -> str:
    """A random URL-safe token (128 bits)."""
    return secrets.token_urlsafe(16)


class TokenGate:
    """An authenticating front for a viser server on 127.0.0.1:``backend_port``.

    Guarantees: a request reaches viser only if its path starts with ``/<token>`` (the
    prefix is removed before forwarding; the response sets the :data:`COOKIE` so that the
    page's absolute asset URLs work) or it carries that cookie; any other request gets 403
    and nothing of it is forwarded. Runs its own event loop on a daemon thread.
    """

    def __init__(self, address: ListenAddress, backend_port: int, token: str):
        family, addr = address.addresses[0]
        self._sock = bind_socket(family, addr, address.host, address.port)
        self.port = self._sock.getsockname()[1]
        self.backend_port, self.token = backend_port, token
        self._prefix = f"/{token}"
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        """Start serving; returns once the socket accepts connections (or raises)."""
        self._thread = threading.Thread(target=self._run, name="mapweave-ui-gate", daemon=True)
        self._thread.start()
        self._started.wait(10)
        if self._error is not None:
            raise self._error

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            try:
                self._loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:  # loop already closed
                pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as e:  # reported to start() when it failed before serving
            self._error = e
            self._started.set()
        finally:
            self._loop.close()

    async def _serve(self) -> None:
        import websockets.asyncio.server as ws_server

        self._stop = asyncio.Event()
        quiet = logging.getLogger(f"{__name__}.websockets")
        quiet.setLevel(logging.CRITICAL)  # rejected handshakes are expected, not errors
        async with ws_server.serve(
            self._websocket,
            sock=self._sock,
            process_request=self._http,
            select_subprotocol=lambda _conn, offered: offered[0] if offered else None,
            compression=None,
            max_size=MAX_MESSAGE,
            logger=quiet,
        ):
            self._started.set()
            await self._stop.wait()

    # -- requests ---------------------------------------------------------------------------
    def backend_path(self, path: str, cookies: str) -> str | None:
        """The path to forward to viser, or None when the request has no valid token."""
        if path == self._prefix or path.startswith((self._prefix + "/", self._prefix + "?")):
            rest = path[len(self._prefix) :]
            return rest if rest.startswith("/") else "/" + rest
        for part in cookies.split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE and hmac.compare_digest(value, self.token):
                return path
        return None

    async def _http(self, conn, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = self.backend_path(request.path, request.headers.get("Cookie", ""))
        if path is None:
            return conn.respond(
                403, "mapweave ui: open the URL that `mapweave ui` printed (it has the token)\n"
            )
        if request.headers.get("Upgrade", "").lower() == "websocket":
            return None  # the handshake goes on; _websocket forwards the connection
        status, reason, headers, body = await asyncio.to_thread(
            self._fetch, path, request.headers.get("Accept-Encoding", "")
        )
        out = Headers(headers)
        out["Set-Cookie"] = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict"
        return Response(status, reason, out, body)

    def _fetch(self, path: str, accept_encoding: str):
        """(status, reason, headers, body) of GET ``path`` from viser."""
        c = http.client.HTTPConnection("127.0.0.1", self.backend_port, timeout=30)
        try:
            c.request("GET", path, headers={"Accept-Encoding": accept_encoding})
            r = c.getresponse()
            keep = ("Content-Type", "Content-Length", "Content-Encoding")
            headers = [(k, v) for k, v in r.getheaders() if k.title() in keep]
            return r.status, r.reason, headers, r.read()
        finally:
            c.close()

    async def _websocket(self, conn) -> None:
        import websockets.asyncio.client as ws_client
        from websockets.exceptions import WebSocketException

        path = self.backend_path(conn.request.path, conn.request.headers.get("Cookie", ""))
        sub = conn.subprotocol
        try:
            async with ws_client.connect(
                f"ws://127.0.0.1:{self.backend_port}{path}",
                subprotocols=[sub] if sub else None,
                compression=None,
                max_size=MAX_MESSAGE,
            ) as upstream:
                pipes = [
                    asyncio.create_task(_pipe(conn, upstream)),
                    asyncio.create_task(_pipe(upstream, conn)),
                ]
                _, pending = await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
        except (OSError, WebSocketException) as e:
            log.debug("ui gate: websocket to viser ended: %s", e)


async def _pipe(src, dst) -> None:
    """Copy messages from ``src`` to ``dst`` until either side closes."""
    from websockets.exceptions import ConnectionClosed

    try:
        async for message in src:
            await dst.send(message)
    except ConnectionClosed:
        pass
