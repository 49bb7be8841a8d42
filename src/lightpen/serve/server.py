"""The console's local web server (aiohttp): the page, its state, its commands.

Routes:

* ``GET /``, ``/console.js``, ``/console.css``: the page (package data, no network resources);
* ``GET /api/state``: the console's state as JSON (:meth:`Console.state`);
* ``GET /api/frame.jpg``: the last frame, downscaled;
* ``GET /ws``: a WebSocket on which the server pushes the state with the frame image after each
  frame (the newest only: a slow page skips states, it never lags behind), and the page answers
  ``{"ack": seq}`` so that the server knows the latency to the page;
* ``POST /api/take``, ``/api/mode`` (``{"mode": "measure" | "calibrate"}``), ``/api/calibrate``,
  ``/api/reset``: commands; they need the header ``X-Lightpen: 1``, which a page of another site
  cannot send without the server's consent (none is given), so only the console's own page can
  command it;
* ``GET /download/{result,target,report,observations}``: the calibration's files.

Requests whose ``Host`` header names another host than the one served are refused (a DNS
rebinding page cannot reach the console through a name of its own).
"""

from __future__ import annotations

import asyncio
import errno
import json
import signal
import socket
import threading
import time
from collections import OrderedDict
from importlib import resources

from aiohttp import WSMsgType, web

from ..errors import InputError
from .console import CALIBRATION_FILES, Console

__all__ = ["ConsoleServer", "LOOPBACK_HOSTS"]

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
_STATIC = {
    "/": ("index.html", "text/html"),
    "/console.js": ("console.js", "text/javascript"),
    "/console.css": ("console.css", "text/css"),
}
_CONTENT = {
    "result": "application/json",
    "target": "application/x-yaml",
    "report": "text/html",
    "observations": "application/json",
}


def _static(name: str) -> bytes:
    return (resources.files("lightpen.serve") / "static" / name).read_bytes()


class _Hub:
    """The page connections: each gets the newest state, sent from the event loop."""

    def __init__(self, console: Console, max_push_hz: float):
        self.console = console
        self.min_interval = 1.0 / max_push_hz
        self.clients: dict = {}
        self.latest: tuple | None = None
        self.arrivals: OrderedDict = OrderedDict()

    def offer(self, seq: int, text: str, arrival: float) -> None:
        """A new state (loop thread)."""
        self.latest = (seq, text, arrival)
        self.arrivals[seq] = arrival
        while len(self.arrivals) > 256:
            self.arrivals.popitem(last=False)
        for event in self.clients.values():
            event.set()

    async def sender(self, ws: web.WebSocketResponse, event: asyncio.Event) -> None:
        while not ws.closed:
            await event.wait()
            event.clear()
            if self.latest is None:
                continue
            seq, text, arrival = self.latest
            start = time.perf_counter()
            try:
                await ws.send_str(text)
            except (ConnectionError, RuntimeError):
                return
            now = time.perf_counter()
            self.console.latency_ms["pushed"] = round(1e3 * (now - arrival), 2)
            await asyncio.sleep(max(0.0, self.min_interval - (now - start)))

    def ack(self, seq) -> None:
        arrival = self.arrivals.get(seq) if isinstance(seq, int) else None
        if arrival is not None:
            self.console.latency_ms["page"] = round(1e3 * (time.perf_counter() - arrival), 2)


class ConsoleServer:
    """Serve a :class:`Console` on ``host:port`` until stopped.

    Parameters
    ----------
    console : Console
    host : str
    port : int
        0 picks a free port (see :attr:`port` once started).
    max_push_hz : float
        Most states a second pushed to each page.
    """

    def __init__(self, console: Console, host: str = "127.0.0.1", port: int = 8765,
                 max_push_hz: float = 30.0):  # fmt: skip
        self.console = console
        self.host = host
        self.port = int(port)
        self.hub = _Hub(console, max_push_hz)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._engine: threading.Thread | None = None
        self._allowed_hosts: set = set()

    # -- the app -----------------------------------------------------------------------------

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._guard])
        for path in _STATIC:
            app.router.add_get(path, self._page)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/frame.jpg", self._frame)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/take", self._take)
        app.router.add_post("/api/mode", self._mode)
        app.router.add_post("/api/calibrate", self._calibrate)
        app.router.add_post("/api/reset", self._reset)
        app.router.add_get("/download/{key}", self._download)
        return app

    @web.middleware
    async def _guard(self, request: web.Request, handler):
        host = (request.host or "").lower()
        if self._allowed_hosts and host not in self._allowed_hosts:
            return web.Response(status=421, text="unknown host\n")
        if request.method == "POST" and request.headers.get("X-Lightpen") != "1":
            return web.Response(status=403, text="commands need the header X-Lightpen: 1\n")
        response = await handler(request)
        response.headers.setdefault("Cache-Control", "no-store")
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        return response

    async def _page(self, request: web.Request) -> web.Response:
        name, kind = _STATIC[request.path]
        return web.Response(body=_static(name), content_type=kind, charset="utf-8")

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self.console.state())

    async def _frame(self, request: web.Request) -> web.Response:
        seq, jpeg = self.console.jpeg()
        if jpeg is None:
            return web.Response(status=404, text="no frame yet\n")
        return web.Response(body=jpeg, content_type="image/jpeg", headers={"X-Frame": str(seq)})

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        event = asyncio.Event()
        self.hub.clients[ws] = event
        if self.hub.latest is not None:
            event.set()
        sender = asyncio.ensure_future(self.hub.sender(ws, event))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    doc = json.loads(msg.data)
                except ValueError:
                    continue
                if isinstance(doc, dict) and "ack" in doc:
                    self.hub.ack(doc["ack"])
        finally:
            self.hub.clients.pop(ws, None)
            sender.cancel()
        return ws

    async def _take(self, request: web.Request) -> web.Response:
        self.console.take()
        return web.json_response({"ok": True})

    async def _mode(self, request: web.Request) -> web.Response:
        try:
            doc = await request.json()
            self.console.set_mode(doc.get("mode") if isinstance(doc, dict) else None)
        except (ValueError, InputError) as exc:
            return web.json_response({"ok": False, "error": str(exc)}, status=400)
        return web.json_response({"ok": True})

    async def _calibrate(self, request: web.Request) -> web.Response:
        self.console.calibrate()
        return web.json_response({"ok": True})

    async def _reset(self, request: web.Request) -> web.Response:
        self.console.reset_session()
        return web.json_response({"ok": True})

    async def _download(self, request: web.Request) -> web.StreamResponse:
        key = request.match_info["key"]
        path = None
        if key in CALIBRATION_FILES:  # the report may be rendered now: off the event loop
            path = await asyncio.get_running_loop().run_in_executor(
                None, self.console.download, key
            )
        if path is None:
            return web.Response(status=404, text="no such file (calibrate first)\n")
        name = CALIBRATION_FILES[key]
        return web.FileResponse(
            path,
            headers={
                "Content-Disposition": f'attachment; filename="{name}"',
                "Content-Type": _CONTENT[key],
            },
        )

    # -- running -----------------------------------------------------------------------------

    def run(self, ready=None, handle_signals: bool = True, on_bound=None) -> None:
        """Bind, start the console's engine, serve until SIGTERM / SIGINT or :meth:`stop`.

        Parameters
        ----------
        ready : callable, optional
            Called with the URL once the port is bound.
        handle_signals : bool
            Stop on SIGTERM and SIGINT (only from the main thread).
        on_bound : callable, optional
            Called without arguments once the port is bound, before the engine starts (e.g.
            to create the output files only when the console will run).

        Raises
        ------
        InputError
            If the port is in use or the host cannot be bound.
        """
        asyncio.run(self._main(ready, handle_signals, on_bound))

    def stop(self) -> None:
        """Stop serving (any thread)."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # the loop has already closed
                pass

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def _publish(self, console: Console, seq: int, arrival: float) -> None:
        text = json.dumps(console.state(with_image=True), separators=(",", ":"))
        loop = self._loop
        if loop is None:
            return
        try:
            loop.call_soon_threadsafe(self.hub.offer, seq, text, arrival)
        except RuntimeError:  # the loop closed while the engine finished its frame
            pass

    async def _main(self, ready, handle_signals: bool, on_bound) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        runner = web.AppRunner(self.app(), handle_signals=False, access_log=None)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port)
            try:
                await site.start()
            except OSError as exc:
                raise _bind_error(exc, self.host, self.port) from None
            sockets = getattr(site._server, "sockets", None)  # asyncio.Server's; not in the ABC
            sock = sockets[0] if sockets else None
            if sock is not None:
                self.port = int(sock.getsockname()[1])
            names = {self.host.lower(), *LOOPBACK_HOSTS, "[::1]"}
            self._allowed_hosts = {f"{h}:{self.port}" for h in names} | {
                f"[{self.host.lower()}]:{self.port}"
            }
            if self.host in ("0.0.0.0", "::", ""):
                self._allowed_hosts = set()  # served to the network on purpose: any name
            if on_bound is not None:
                on_bound()
            if handle_signals:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    self._loop.add_signal_handler(sig, self._stop.set)
            self.console.publish = self._publish
            self._engine = threading.Thread(
                target=self.console.run, kwargs={"linger": True}, name="lightpen-console",
                daemon=True,
            )  # fmt: skip
            self._engine.start()
            if ready is not None:
                ready(self.url)
            await self._stop.wait()
        finally:
            if handle_signals:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    self._loop.remove_signal_handler(sig)
            self.console.stop()
            for ws in list(self.hub.clients):
                await ws.close(code=1001, message=b"server stopped")
            await runner.cleanup()
            if self._engine is not None:
                # The engine ends its frame and its worker's job (an estimate: seconds at most)
                # before the process may exit (native code in a thread at exit can abort).
                await asyncio.get_running_loop().run_in_executor(None, self._engine.join, 60.0)
            self._loop = None


def _bind_error(exc: OSError, host: str, port: int) -> InputError:
    where = f"{host}:{port}"
    if exc.errno == errno.EADDRINUSE:
        return InputError(f"port {port} is in use: stop what uses it or give another --port", where)
    if exc.errno in (errno.EADDRNOTAVAIL, socket.EAI_NONAME) or isinstance(exc, socket.gaierror):
        return InputError("no such address on this machine (--host)", where)
    if exc.errno == errno.EACCES:
        return InputError(f"not allowed to listen on port {port} (ports below 1024 need root)",
                          where)  # fmt: skip
    return InputError(f"cannot listen there ({exc.strerror or exc})", where)
