"""The local API: HTTP/1.1 + JSON on a Unix domain socket, served with aiohttp.

The contract (every endpoint, body, status code and error) is ``docs/api.md``; this module
implements it on top of the engine, seen as :class:`printerd.daemon.service.PrintService`,
whose methods are thread-safe and may block (SQLite commits, fsync), so every call runs in a thread pool:
one pool for document submissions, another for everything else, so that a burst of large
uploads never delays ``GET /v1/status``.

Who is asking comes from the kernel, not from the request: each request's peer uid, gid and
pid are read with ``SO_PEERCRED`` from the connection's socket. The peer's uid owns the jobs
it submits. A user may cancel, hold or release only their own jobs (or the jobs a trusted
submitter queued on their behalf); root and members of the operator group may act on any
job and alone may pause and resume printers. The ``user=`` name passed with a submission is
believed only from root and the ``lp`` user (the CUPS backend); both the peer and the name
are recorded on the job.

The daemon never opens a path on a client's behalf (documents arrive as bytes), never shows
a traceback to a client (errors are ``{"error": {"code", "message"}}``, including HTTP the
parser refused), and keeps serving whatever arrives on the socket.

Use::

    app = make_app(engine, config)
    server = await serve_unix(app, config.socket, mode=config.socket_mode,
                              group=config.socket_group, sock=activated_socket_or_None)
    ...
    await server.stop()
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import grp
import json
import logging
import os
import pwd
import socket
import stat
import struct
import tempfile
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aiohttp import web
from aiohttp.web_protocol import RequestHandler

from printerd.daemon.config import Config
from printerd.daemon.errors import BadRequest, EngineError, Forbidden, NotFound, TooLarge, Unavailable
from printerd.daemon.jobs import TERMINAL_STATES
from printerd.daemon.service import PrintService

__all__ = ["Peer", "ApiServer", "make_app", "serve_unix", "bind_unix_socket", "peer_of", "is_operator",
           "TRUSTED_SUBMITTERS", "TERMINAL_JOB_STATES", "HEARTBEAT_SECONDS"]

log = logging.getLogger("printerd.api")

#: Users whose ``user=`` on a submission is believed (besides root): the CUPS backend runs as lp.
TRUSTED_SUBMITTERS = ("lp",)

#: RFC 8011 job states after which a job never changes again (:mod:`printerd.daemon.jobs`).
TERMINAL_JOB_STATES = TERMINAL_STATES

#: An event stream with nothing to say sends ``{"type": "heartbeat"}`` this often, so that
#: both ends notice a peer that went away.
HEARTBEAT_SECONDS = 15.0

#: Documents read and handed to the engine at once; the others wait before their bodies are
#: read, which bounds the memory uploads take (at most this many times max_document_bytes).
CONCURRENT_UPLOADS = 4

_CHUNK = 1 << 16
_MAX_TEXT = 1024  # characters of a title, user name or origin

_PEERCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid


# --------------------------------------------------------------------------- who is asking
@dataclass(frozen=True)
class Peer:
    """The process at the other end of a connection, as the kernel reports it (``SO_PEERCRED``)."""

    pid: int
    uid: int
    gid: int

    @property
    def name(self) -> str:
        """The uid's user name, or the number as text when the user database has none."""
        try:
            return pwd.getpwuid(self.uid).pw_name
        except KeyError:
            return str(self.uid)

    def __str__(self) -> str:
        return f"uid {self.uid} ({self.name}) pid {self.pid}"


def peer_of(request: web.BaseRequest) -> Peer:
    """The :class:`Peer` of ``request``'s connection, from the socket's ``SO_PEERCRED``."""
    transport = request.transport
    sock = transport.get_extra_info("socket") if transport is not None else None
    if sock is None or sock.family != socket.AF_UNIX:
        # Only a Unix socket tells who is asking; anything else is refused outright.
        raise Forbidden("the API answers only on its Unix socket (no peer credentials here)")
    pid, uid, gid = _PEERCRED.unpack(sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _PEERCRED.size))
    return Peer(pid=pid, uid=uid, gid=gid)


def is_operator(peer: Peer, operator_group: str | None) -> bool:
    """Whether ``peer`` is root or a member of ``operator_group``.

    Membership counts the peer's gid and the supplementary groups the user database gives
    its uid (:func:`os.getgrouplist`), so adding a user to the group takes effect at once.
    """
    if peer.uid == 0:
        return True
    if not operator_group:
        return False
    try:
        gid = grp.getgrnam(operator_group).gr_gid
    except KeyError:
        return False
    if peer.gid == gid:
        return True
    try:
        user = pwd.getpwuid(peer.uid)
    except KeyError:
        return False
    return gid in os.getgrouplist(user.pw_name, user.pw_gid)


def _is_trusted_submitter(peer: Peer) -> bool:
    return peer.uid == 0 or peer.name in TRUSTED_SUBMITTERS


# --------------------------------------------------------------------------- errors
def _one_line(text: str) -> str:
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in str(text)).strip()


def _error(status: int, code: str, message: str, headers: dict[str, str] | None = None) -> web.Response:
    body = json.dumps({"error": {"code": code, "message": _one_line(message)[:500]}})
    return web.Response(status=status, text=body + "\n", content_type="application/json", headers=headers)


_HTTP_CODES = {400: "bad-request", 403: "forbidden", 404: "not-found", 405: "method-not-allowed",
               408: "timeout", 409: "conflict", 411: "length-required", 413: "too-large",
               415: "unsupported", 431: "bad-request", 503: "unavailable"}


@web.middleware
async def _errors_as_json(request: web.Request, handler: Callable) -> web.StreamResponse:
    """Every refusal as ``{"error": {"code", "message"}}``; never a traceback."""
    try:
        if request.version.major != 1:  # the parser takes any HTTP/x.y; this API is HTTP/1.x
            raise BadRequest(f"HTTP/{request.version.major}.{request.version.minor} is not spoken here: use HTTP/1.1")
        return await handler(request)
    except EngineError as exc:
        return _error(exc.status, exc.code, exc.message)
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        if exc.status == 404:
            message = f"no such endpoint: {request.method} {request.path} (see docs/api.md)"
        elif exc.status == 405:
            message = f"{request.method} is not allowed on {request.path}"
        else:
            message = exc.reason or exc.text or "refused"
        headers = {"Allow": exc.headers["Allow"]} if "Allow" in exc.headers else None
        return _error(exc.status, _HTTP_CODES.get(exc.status, "error"), message, headers)
    except (asyncio.CancelledError, ConnectionError):
        raise
    except Exception:  # noqa: BLE001 - logged here, a one-line 500 for the client
        log.exception("internal error answering %s %s", request.method, request.path)
        return _error(500, "internal-error", "internal error (details are in the daemon's log)")


class _JsonErrorHandler(RequestHandler):
    """aiohttp's connection handler, answering what its HTTP parser refused in JSON too.

    Malformed request lines, headers or chunked encodings never reach the application (and
    its middleware): aiohttp answers them itself, in text/plain. This answers them as the
    API's error body instead, and logs them at debug level (any client can send garbage).
    """

    __slots__ = ()

    def handle_error(self, request, status=500, exc=None, message=None):  # noqa: D102 - aiohttp's hook
        if request.writer.output_size > 0:
            raise ConnectionError("response already started; cannot send the error")
        if isinstance(exc, ConnectionError):  # the client went away mid-request: nobody to answer
            log.debug("client went away: %s", exc)
            resp = _error(400, "bad-request", "connection lost")
        elif status >= 500:
            log.error("internal error handling a request", exc_info=exc)
            resp = _error(status, "internal-error", "internal error (details are in the daemon's log)")
        else:
            log.debug("refused a malformed request: %s", message or exc)
            text = message or (str(exc) if exc is not None else "") or "malformed request"
            text = text.strip().splitlines()[0] if text.strip() else "malformed request"  # the parser draws a caret below
            resp = _error(status, _HTTP_CODES.get(status, "bad-request"), f"malformed HTTP request: {text}")
        resp.force_close()
        return resp


class _Runner(web.AppRunner):
    """An AppRunner whose connections are :class:`_JsonErrorHandler`\\ s."""

    @property
    def server(self):  # the protocol factory the sites hand to loop.create_server
        inner = super().server
        if inner is None:
            return None

        def factory() -> RequestHandler:
            handler = inner()
            handler.__class__ = _JsonErrorHandler  # same slots; only handle_error differs
            return handler

        return factory


# --------------------------------------------------------------------------- request parsing
def _flag(request: web.Request, name: str) -> bool:
    value = request.query.get(name)
    if value is None:
        return False
    v = value.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("", "0", "false", "no", "off"):
        return False
    raise BadRequest(f"query parameter {name!r} must be 1 or 0, got {value!r}")


def _text(request: web.Request, name: str, *, max_chars: int = _MAX_TEXT) -> str | None:
    value = request.query.get(name)
    if value is None:
        return None
    if len(value) > max_chars:
        raise BadRequest(f"query parameter {name!r} is longer than {max_chars} characters")
    return _one_line(value)


def _job_id(text: str) -> int:
    if not (text.isascii() and text.isdigit()):
        raise BadRequest(f"a job id is a positive integer, not {text!r}")
    value = int(text)
    if value > 2**63 - 1:
        raise NotFound(f"no job {value}")
    return value


def _job_id_param(request: web.Request) -> int:
    return _job_id(request.match_info["id"])


# --------------------------------------------------------------------------- the application
_ENGINE = web.AppKey("engine", PrintService)
_CONFIG = web.AppKey("config", Config)


class _State:
    """Per-application resources: thread pools, the upload gate, the open event streams."""

    def __init__(self) -> None:
        self.submit_pool = ThreadPoolExecutor(CONCURRENT_UPLOADS, thread_name_prefix="api-submit")
        self.query_pool = ThreadPoolExecutor(8, thread_name_prefix="api-query")
        self.uploads = asyncio.Semaphore(CONCURRENT_UPLOADS)
        self.streams: set[_EventBuffer] = set()
        self.closing = False

    def close(self) -> None:
        self.submit_pool.shutdown(wait=False, cancel_futures=True)
        self.query_pool.shutdown(wait=False, cancel_futures=True)


_STATE = web.AppKey("state", _State)


async def _call(request: web.Request, fn: Callable, *args: Any, pool: str = "query", **kwargs: Any) -> Any:
    state: _State = request.app[_STATE]
    executor = state.submit_pool if pool == "submit" else state.query_pool
    return await asyncio.get_running_loop().run_in_executor(executor, functools.partial(fn, *args, **kwargs))


def _json(data: Any, status: int = 200) -> web.Response:
    return web.Response(status=status, text=json.dumps(data) + "\n", content_type="application/json")


async def _answer(request: web.Request, fn: Callable, *args: Any, key: str | None = None, **kwargs: Any) -> web.Response:
    """``fn(*args, **kwargs)`` as a JSON answer (under ``key`` if given), encoded in the pool too.

    A long job list is encoded off the event loop, so it never delays other requests.
    """
    def work() -> str:
        result = fn(*args, **kwargs)
        return json.dumps({key: result} if key else result) + "\n"

    return web.Response(text=await _call(request, work), content_type="application/json")


def make_app(engine: PrintService, config: Config) -> web.Application:
    """The API as an :class:`aiohttp.web.Application` serving ``engine``.

    Parameters
    ----------
    engine : PrintService
        The daemon's engine (:class:`printerd.daemon.engine.Engine`), as the fronts see it.
    config : Config
        The daemon's config; read here: ``operator_group`` (str or None) and
        ``max_document_bytes`` (int).
    """
    app = web.Application(middlewares=[_errors_as_json],
                          client_max_size=max(int(config.max_document_bytes), 1 << 20))
    app[_ENGINE] = engine
    app[_CONFIG] = config

    async def startup(app: web.Application) -> None:
        app[_STATE] = _State()

    async def shutdown(app: web.Application) -> None:
        state: _State = app[_STATE]
        state.closing = True
        for stream in list(state.streams):
            stream.wake()

    async def cleanup(app: web.Application) -> None:
        app[_STATE].close()

    app.on_startup.append(startup)
    app.on_shutdown.append(shutdown)
    app.on_cleanup.append(cleanup)
    app.add_routes([
        web.get("/v1/status", _status),
        web.get("/v1/printers", _printers),
        web.get("/v1/printers/{name}", _printer),
        web.post("/v1/printers/{name}/pause", _pause),
        web.post("/v1/printers/{name}/resume", _resume),
        web.post("/v1/jobs", _submit),
        web.get("/v1/jobs", _jobs),
        web.get("/v1/jobs/{id}", _job),
        web.post("/v1/jobs/{id}/cancel", _cancel),
        web.post("/v1/jobs/{id}/hold", _hold),
        web.post("/v1/jobs/{id}/release", _release),
        web.get("/v1/events", _events),
    ])
    return app


# --------------------------------------------------------------------------- handlers
async def _status(request: web.Request) -> web.Response:
    return await _answer(request, request.app[_ENGINE].status)


async def _printers(request: web.Request) -> web.Response:
    return await _answer(request, request.app[_ENGINE].printers, key="printers")


async def _printer(request: web.Request) -> web.Response:
    return await _answer(request, request.app[_ENGINE].printer, request.match_info["name"])


def _require_operator(request: web.Request, peer: Peer, what: str) -> None:
    group = request.app[_CONFIG].operator_group
    if not is_operator(peer, group):
        who = f"root or the operator group ({group})" if group else "root"
        raise Forbidden(f"only {who} may {what}; you are {peer.name}")


def _printer_action(verb: str, past: str) -> Callable[[web.Request], Any]:
    """The handler of ``POST /v1/printers/NAME/VERB`` (``pause``, ``resume``): operators only."""

    async def handler(request: web.Request) -> web.Response:
        name = request.match_info["name"]
        peer = peer_of(request)
        _require_operator(request, peer, f"{verb} printer {name}")
        engine = request.app[_ENGINE]
        result = await _call(request, getattr(engine, verb), name)
        log.info("printer %s %s by %s", name, past, peer)
        return _json(result if isinstance(result, dict) else await _call(request, engine.printer, name))

    return handler


_pause = _printer_action("pause", "paused")
_resume = _printer_action("resume", "resumed")


async def _read_document(request: web.Request, limit: int) -> list[bytes]:
    """The request body's chunks, refused with 413 as soon as it is known to exceed ``limit`` bytes.

    The chunks are joined in the submission pool, not on the event loop (10 MB take a few ms).
    """
    if request.content_length is not None and request.content_length > limit:
        raise TooLarge(f"document of {request.content_length} bytes is over the limit of {limit} bytes")
    chunks, size = [], 0
    async for chunk in request.content.iter_chunked(_CHUNK):
        size += len(chunk)
        if size > limit:
            raise TooLarge(f"document is over the limit of {limit} bytes")
        chunks.append(chunk)
    if size == 0:
        raise BadRequest("empty document: send the document's bytes as the request body")
    return chunks


async def _submit(request: web.Request) -> web.Response:
    peer = peer_of(request)
    printer = _text(request, "printer")
    title = _text(request, "title") or ""
    hold = _flag(request, "hold")
    origin = _text(request, "origin", max_chars=64) or "api"
    user = _text(request, "user", max_chars=256)
    if user is not None and user != peer.name and not _is_trusted_submitter(peer):
        raise Forbidden(f"only root or {', '.join(TRUSTED_SUBMITTERS)} may submit on behalf of another user "
                        f"(user={user!r}); you are {peer.name}")
    state: _State = request.app[_STATE]
    if state.closing:
        raise Unavailable("printerd is shutting down; not accepting jobs")
    async with state.uploads:
        t0 = time.perf_counter()
        chunks = await _read_document(request, int(request.app[_CONFIG].max_document_bytes))
        engine = request.app[_ENGINE]
        t_read = time.perf_counter()

        def accept() -> str:
            t_start = time.perf_counter()
            document = b"".join(chunks)
            chunks.clear()
            job = engine.submit(document, printer=printer or None, title=title, hold=hold, owner_uid=peer.uid,
                                owner=peer.name, requesting_user=user or None, origin=origin)
            t_end = time.perf_counter()
            log.info("job %s accepted: %d bytes from %s%s (read %.0f ms, queued %.0f ms, spooled %.0f ms)",
                     job.get("id"), len(document), peer, f" for {user}" if user else "",
                     1000 * (t_read - t0), 1000 * (t_start - t_read), 1000 * (t_end - t_start))
            return json.dumps(job) + "\n"

        text = await _call(request, accept, pool="submit")
    return web.Response(status=201, text=text, content_type="application/json")


async def _jobs(request: web.Request) -> web.Response:
    return await _answer(request, request.app[_ENGINE].jobs, key="jobs", all=_flag(request, "all"),
                         printer=_text(request, "printer") or None)


async def _job(request: web.Request) -> web.Response:
    return await _answer(request, request.app[_ENGINE].job, _job_id_param(request))


async def _act_on_job(request: web.Request, action: str) -> web.Response:
    """cancel/hold/release: the job's owner, root or the operator group; else 403."""
    job_id = _job_id_param(request)
    peer = peer_of(request)
    engine = request.app[_ENGINE]
    job = await _call(request, engine.job, job_id)
    own = job.get("owner_uid") == peer.uid
    # A job a trusted submitter (the CUPS backend) queued for a user is that user's too.
    on_behalf = (job.get("requesting_user") == peer.name and job.get("owner_uid") is not None
                 and _is_trusted_submitter(Peer(pid=0, uid=job["owner_uid"], gid=0)))
    if not (own or on_behalf or is_operator(peer, request.app[_CONFIG].operator_group)):
        group = request.app[_CONFIG].operator_group
        who = f"its owner, root or the operator group ({group})" if group else "its owner or root"
        raise Forbidden(f"job {job_id} belongs to {job.get('owner')}; only {who} may {action} it; "
                        f"you are {peer.name}")
    result = await _call(request, getattr(engine, action), job_id)
    log.info("job %d: %s by %s", job_id, action, peer)
    return _json(result if isinstance(result, dict) else await _call(request, engine.job, job_id))


async def _cancel(request: web.Request) -> web.Response:
    return await _act_on_job(request, "cancel")


async def _hold(request: web.Request) -> web.Response:
    return await _act_on_job(request, "hold")


async def _release(request: web.Request) -> web.Response:
    return await _act_on_job(request, "release")


# --------------------------------------------------------------------------- event stream
class _EventBuffer:
    """Engine events waiting for one stream, the latest state per object only.

    Every event carries the object's whole state, so an older state of the same object
    still waiting to be sent is replaced rather than queued: a slow reader costs memory
    proportional to the number of objects, not of changes, and the callback never blocks.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, accept: Callable[[dict], bool]) -> None:
        self._loop = loop
        self._accept = accept
        self._pending: OrderedDict[tuple, dict] = OrderedDict()
        self._ready = asyncio.Event()

    def callback(self, event: dict) -> None:
        """Called from engine threads: hands the event to the loop, never blocks."""
        with contextlib.suppress(RuntimeError):  # the loop is closed: the daemon is stopping
            self._loop.call_soon_threadsafe(self._put, event)

    def _put(self, event: dict) -> None:
        try:
            if not self._accept(event):
                return
            key = (event["type"], _event_object_key(event))
        except (KeyError, TypeError):
            return
        self._pending.pop(key, None)
        self._pending[key] = event
        self._ready.set()

    def wake(self) -> None:
        self._ready.set()

    async def get(self, timeout: float) -> list[dict]:
        """The events waiting, after waiting up to ``timeout`` seconds for one."""
        if not self._pending:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._ready.wait(), timeout)
        self._ready.clear()
        events = list(self._pending.values())
        self._pending.clear()
        return events


def _event_object_key(event: dict) -> object:
    if event["type"] == "job":
        return event["job"]["id"]
    if event["type"] == "printer":
        return event["printer"]["name"]
    raise KeyError(event["type"])


async def _events(request: web.Request) -> web.StreamResponse:
    engine = request.app[_ENGINE]
    state: _State = request.app[_STATE]
    job_param = request.query.get("job")
    job_id = _job_id(job_param) if job_param is not None else None
    printer = _text(request, "printer")

    def accept(event: dict) -> bool:
        if event["type"] == "job":
            job = event["job"]
            if job_id is not None:
                return job["id"] == job_id
            return printer is None or job.get("printer") == printer
        if event["type"] == "printer":
            if printer is not None:
                return event["printer"]["name"] == printer
            return job_id is None
        return False

    buffer = _EventBuffer(asyncio.get_running_loop(), accept)
    # Subscribe before reading the current state, so that no change falls in between.
    unsubscribe = engine.subscribe(buffer.callback)
    state.streams.add(buffer)
    try:
        first: list[dict] = []
        if printer is not None:
            first.append({"type": "printer", "printer": await _call(request, engine.printer, printer)})
        if job_id is not None:
            first.append({"type": "job", "job": await _call(request, engine.job, job_id)})
        if job_id is None and printer is None:
            first += [{"type": "printer", "printer": p} for p in await _call(request, engine.printers)]
        if job_id is None:
            first += [{"type": "job", "job": j} for j in await _call(request, engine.jobs, printer=printer)]

        response = web.StreamResponse(headers={"Content-Type": "application/x-ndjson",
                                               "Cache-Control": "no-store"})
        await response.prepare(request)
        events = first
        while True:
            if events:
                await response.write(b"".join(json.dumps(e).encode() + b"\n" for e in events))
                if job_id is not None and any(e["type"] == "job" and e["job"].get("state") in TERMINAL_JOB_STATES
                                              for e in events):
                    break
            if state.closing or request.transport is None or request.transport.is_closing():
                break
            events = await buffer.get(HEARTBEAT_SECONDS)
            if not events and not state.closing:
                events = [{"type": "heartbeat", "time": time.time()}]
        with contextlib.suppress(ConnectionError):
            await response.write_eof()
        return response
    finally:
        state.streams.discard(buffer)
        unsubscribe()


# --------------------------------------------------------------------------- the socket
def _group_id(group: str | int | None) -> int | None:
    if group is None or group == "":
        return None
    if isinstance(group, int) or str(group).isdigit():
        return int(group)
    try:
        return grp.getgrnam(str(group)).gr_gid
    except KeyError:
        raise ValueError(f"socket group {group!r} does not exist: create it (groupadd {group}) "
                         f"or set socket-group in the config") from None


def bind_unix_socket(path: str | os.PathLike, mode: int = 0o660, group: str | int | None = None) -> socket.socket:
    """A listening ``AF_UNIX`` socket at ``path``, with ``mode`` and ``group`` before anyone can connect.

    The socket is bound in a fresh private (0700) directory beside ``path``, given its mode
    and group there, then renamed into place: it is never reachable with wider permissions,
    and the process umask is left alone (other threads may be creating files). A stale
    socket file at ``path`` (nothing listening) is replaced; a live one is an error, so two
    daemons never share a socket.

    Raises
    ------
    ValueError
        ``path`` too long for a Unix socket, or ``group`` unknown.
    FileExistsError
        ``path`` exists and is not a socket, or another process is listening on it.
    PermissionError
        ``group`` is not one this process may give files (not root, not a member).
    """
    path = Path(path)
    if len(os.fsencode(path)) > 107:
        raise ValueError(f"socket path {path} is too long for a Unix socket (at most 107 bytes)")
    gid = _group_id(group)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise FileExistsError(f"{path} exists and is not a socket; not replacing it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(os.fspath(path))
        except OSError:
            path.unlink()  # stale: left by a daemon that did not stop cleanly
        else:
            raise FileExistsError(f"another process is listening on {path} (is printerd already running?)")
        finally:
            probe.close()
    private = Path(tempfile.mkdtemp(prefix=".sock-", dir=path.parent))
    staged = private / "s"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        if len(os.fsencode(staged)) > 107:
            raise ValueError(f"socket path {path} is too long to stage beside (at most ~90 bytes)")
        sock.bind(os.fspath(staged))
        if gid is not None:
            try:
                os.chown(staged, -1, gid)
            except PermissionError:
                raise PermissionError(f"cannot give socket {path} the group {group!r}: this process is "
                                      f"neither root nor a member of it") from None
        os.chmod(staged, mode)
        os.rename(staged, path)
        sock.listen(128)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        with contextlib.suppress(OSError):
            staged.unlink()
        raise
    finally:
        with contextlib.suppress(OSError):
            private.rmdir()
    return sock


class ApiServer:
    """The API listening on a Unix socket; :meth:`stop` ends it (see :func:`serve_unix`)."""

    def __init__(self, app: web.Application, path: str | os.PathLike | None, *, mode: int = 0o660,
                 group: str | int | None = None, sock: socket.socket | None = None,
                 shutdown_timeout: float = 5.0) -> None:
        if path is None and sock is None:
            raise ValueError("ApiServer needs a socket path or a listening socket")
        self.app = app
        self.path = Path(path) if path is not None else Path(sock.getsockname())  # type: ignore[union-attr] # sock is set when path is not (checked above)
        self.mode, self.group = mode, group
        self._given = sock
        self._sock: socket.socket | None = None
        self._inode: tuple[int, int] | None = None
        self._runner = _Runner(app, access_log=None, shutdown_timeout=shutdown_timeout)

    async def start(self) -> None:
        """Bind (unless a socket was given) and start answering."""
        await self._runner.setup()
        if self._given is not None:
            self._sock = self._given
            self._sock.setblocking(False)
        else:
            self._sock = bind_unix_socket(self.path, self.mode, self.group)
            st = self.path.lstat()
            self._inode = (st.st_dev, st.st_ino)
        await web.SockSite(self._runner, self._sock).start()
        log.info("API listening on %s", self.path)

    async def stop(self) -> None:
        """Stop accepting, end event streams, let requests in flight finish, remove our socket file.

        A socket handed over by the service manager (``sock=``) is left in place: it owns it.
        """
        await self._runner.cleanup()
        if self._inode is not None:
            with contextlib.suppress(OSError):
                st = self.path.lstat()
                if (st.st_dev, st.st_ino) == self._inode:  # still ours, not a successor's
                    self.path.unlink()
            self._inode = None


async def serve_unix(app: web.Application, path: str | os.PathLike | None, *, mode: int = 0o660,
                     group: str | int | None = None, sock: socket.socket | None = None) -> ApiServer:
    """Start serving ``app`` on a Unix socket and return the running :class:`ApiServer`.

    Parameters
    ----------
    app
        From :func:`make_app`.
    path
        The socket's path (``config.socket``); created by :func:`bind_unix_socket` with
        ``mode`` (``config.socket_mode``) and ``group`` (``config.socket_group``, None:
        the daemon's own group).
    sock
        An already listening ``AF_UNIX`` socket (systemd socket activation, ``listen_fds``):
        served as it is; its mode and group are the service manager's.
    """
    server = ApiServer(app, path, mode=mode, group=group, sock=sock)
    await server.start()
    return server
