"""IPP over HTTP (RFC 8010 section 4): ``POST /ipp/print/NAME`` with ``application/ipp``.

The front runs on the daemon's event loop, on TCP sites at the ``[ipp] listen`` addresses
only (none unless configured). Bounds, so that no request can take the daemon down:

- a request body is at most ``max-document-size`` plus :data:`MAX_ATTRIBUTE_BYTES`
  (refused with HTTP 413 and the connection closed), and at most
  :data:`CONCURRENT_REQUESTS` requests longer than :data:`MAX_ATTRIBUTE_BYTES` (or of
  unknown length) are read and handled at once (the others wait their turn; queries never do);
- the attributes are at most :data:`MAX_ATTRIBUTE_BYTES` and 10 000 attributes;
- a request that is not IPP, or is malformed, gets ``client-error-bad-request`` (with the
  byte offset in ``status-message``) and the connection is closed.

Use::

    server = IppServer(engine)
    await server.start([("127.0.0.1", 8632)])
    ...
    await server.stop()
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re

from aiohttp import web

from printerd.daemon.service import PrintService

from .encoding import IppError, Message, Tag, decode, encode
from .operations import IppService, Status

__all__ = ["IppServer", "make_app", "MAX_ATTRIBUTE_BYTES", "CONCURRENT_REQUESTS", "IPP_PATH"]

log = logging.getLogger("printerd.ipp")

#: Bytes of attributes a request may carry before its document.
MAX_ATTRIBUTE_BYTES = 1 << 20
IPP_PATH = "/ipp/print/{name}"
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]{1,253})(:\d{1,5})?$")
_SWEEP_EVERY = 10.0

_SERVICE = web.AppKey("ipp_service", IppService)
_UPLOADS = web.AppKey("ipp_uploads", asyncio.Semaphore)

#: Requests whose bodies are read at once; the others wait before reading theirs, which
#: bounds the memory requests take (at most this many times the largest request).
CONCURRENT_REQUESTS = 4


def _bad_request(body: bytes, message: str) -> web.Response:
    """``client-error-bad-request`` for a request we could not decode; closes the connection."""
    request_id = int.from_bytes(body[4:8], "big", signed=True) if len(body) >= 8 else 0
    version = (body[0], body[1]) if len(body) >= 2 and body[0] in (1, 2) else (2, 0)
    resp = Message(version, Status.BAD_REQUEST, request_id if request_id > 0 else 0)
    g = resp.new_group(Tag.OPERATION)
    g.add("attributes-charset", Tag.CHARSET, "utf-8")
    g.add("attributes-natural-language", Tag.LANGUAGE, "en")
    g.add("status-message", Tag.TEXT, message[:255])
    r = web.Response(body=encode(resp), content_type="application/ipp", headers={"Connection": "close"})
    r.force_close()
    return r


def _host(request: web.Request) -> str:
    """The Host the client used (for the URIs in answers), if it is a plain host[:port]."""
    host = request.headers.get("Host", "")
    if _HOST.match(host):
        return host
    sock = request.transport.get_extra_info("sockname") if request.transport else None
    if sock:
        h = sock[0]
        return (f"[{h}]" if ":" in h else h) + f":{sock[1]}"
    return "localhost"


async def _ipp(request: web.Request) -> web.StreamResponse:
    service = request.app[_SERVICE]
    name = request.match_info["name"]
    ctype = request.headers.get("Content-Type", "").split(";")[0].strip().lower()
    if ctype != "application/ipp":
        r = web.Response(status=400, text="printerd: send application/ipp (RFC 8010)\n")
        r.force_close()
        return r
    length = request.content_length
    if length is not None and length <= MAX_ATTRIBUTE_BYTES:  # a query: never waits for uploads
        return await _answer(request, service, name)
    async with request.app[_UPLOADS]:
        return await _answer(request, service, name)


async def _answer(request: web.Request, service: IppService, name: str) -> web.StreamResponse:
    limit = service.engine.config.max_document_bytes + MAX_ATTRIBUTE_BYTES
    try:
        body = await request.content.read(limit + 1) if request.can_read_body else b""
        while len(body) <= limit and not request.content.at_eof():
            more = await request.content.read(limit + 1 - len(body))
            if not more:
                break
            body += more
    except (asyncio.CancelledError, ConnectionError):
        raise
    except Exception as exc:  # noqa: BLE001 - a broken HTTP body (chunking, encoding)
        return _bad_request(b"", f"the request body could not be read: {exc}")
    if len(body) > limit:
        r = web.Response(status=413, text=f"printerd: a request is at most {limit} bytes\n")
        r.force_close()
        return r
    try:
        msg = _decode_request(body)
    except IppError as exc:
        log.debug("malformed IPP request from %s: %s", request.remote, exc)
        return _bad_request(body, f"malformed IPP request: {exc}")
    decoded = bool(request.headers.get("Content-Encoding", "").strip().lower() not in ("", "identity"))
    try:
        resp = await service.handle(msg, name, _host(request), decoded_by_http=decoded, peer=str(request.remote))
    except (asyncio.CancelledError, ConnectionError):
        raise
    except Exception:  # noqa: BLE001 - logged; the client gets server-error-internal-error
        log.exception("internal error answering an IPP request for %s", name)
        resp = service._response(msg, Status.INTERNAL_ERROR, "internal error (details are in the daemon's log)")
    return web.Response(body=encode(resp), content_type="application/ipp")


def _decode_request(body: bytes) -> Message:
    """The request in ``body``: its attributes from the first MAX_ATTRIBUTE_BYTES, the
    document all that follows them."""
    head = body[:MAX_ATTRIBUTE_BYTES]
    try:
        msg = decode(head)
    except IppError as exc:
        if len(body) > len(head) and "ends" in str(exc):
            raise IppError(exc.offset, f"the attributes are longer than {MAX_ATTRIBUTE_BYTES} bytes") from None
        raise
    if len(body) > len(head):
        msg.data = body[len(head) - len(msg.data):]
    return msg


async def _get(request: web.Request) -> web.Response:
    name = request.match_info["name"]
    service = request.app[_SERVICE]
    try:
        p = await asyncio.to_thread(service.engine.printer, name)
    except Exception:  # noqa: BLE001 - not found
        raise web.HTTPNotFound(text=f"no printer {name}\n") from None
    return web.Response(text=f"printerd printer {p['name']}: {p['state']} ({', '.join(p['state_reasons'])})\n"
                             f"IPP: POST application/ipp to this URL\n")


def _png(width: int, height: int, rgb: tuple[int, int, int]) -> bytes:
    """A solid-colour RGB PNG (the printer's icon), built by hand: it is four chunks."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\0" + bytes(rgb) * width for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows, 9)) + chunk(b"IEND", b""))


_ICON = _png(128, 128, (0xD4, 0xAF, 0x37))  # gold foil


async def _icon(request: web.Request) -> web.Response:
    """``printer-icons``: the printer's icon (clients show it beside the queue)."""
    return web.Response(body=_ICON, content_type="image/png")


def make_app(service: IppService) -> web.Application:
    """The aiohttp application of the IPP front (routes only; see :class:`IppServer`)."""
    app = web.Application(client_max_size=0)  # the handler bounds the body itself
    app[_SERVICE] = service
    app[_UPLOADS] = asyncio.Semaphore(CONCURRENT_REQUESTS)
    app.router.add_post(IPP_PATH, _ipp)
    app.router.add_get(IPP_PATH, _get)
    app.router.add_get(IPP_PATH + "/icon.png", _icon)
    return app


class IppServer:
    """The IPP front on TCP sites (one per configured address) on the running loop."""

    def __init__(self, engine: PrintService) -> None:
        self.service = IppService(engine)
        self._runner: web.AppRunner | None = None
        self._sweeper: asyncio.Task | None = None
        self.addresses: list[tuple[str, int]] = []

    async def start(self, listen: list[tuple[str, int]] | tuple[tuple[str, int], ...]) -> None:
        """Listen on each ``(host, port)`` (port 0: any free port; see :attr:`addresses`)."""
        self.service.start()
        self._runner = web.AppRunner(make_app(self.service), access_log=None, handle_signals=False,
                                     shutdown_timeout=2.0)
        await self._runner.setup()
        for host, port in listen:
            site = web.TCPSite(self._runner, host, port, reuse_address=True)
            await site.start()
            server = site._server  # the bound sockets tell the port actually given
            for sock in getattr(server, "sockets", []) or []:
                self.addresses.append(sock.getsockname()[:2])
        log.info("IPP front on %s", ", ".join(f"{h}:{p}" for h, p in self.addresses))
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep())

    async def _sweep(self) -> None:
        while True:
            await asyncio.sleep(_SWEEP_EVERY)
            try:
                await self.service.sweep()
            except Exception:  # noqa: BLE001 - the next sweep tries again
                log.exception("IPP front: sweeping incoming jobs")

    async def stop(self) -> None:
        if self._sweeper is not None:
            self._sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sweeper
        self.service.stop()
        if self._runner is not None:
            await self._runner.cleanup()
