"""A small synchronous client of the printerd local API (``docs/api.md``).

Used by ``printerctl``, the CUPS backend and tests; standard library only (``http.client``
over ``AF_UNIX``). Each call opens its own connection, so a :class:`Client` is cheap, holds
no state between calls and survives a daemon restart; use one per thread.

>>> from printerd.client import Client
>>> c = Client()                                   # doctest: +SKIP
>>> job = c.submit(open("card.svbrdf", "rb").read(), title="card")   # doctest: +SKIP
>>> c.wait(job["id"])["state"]                     # doctest: +SKIP
'completed'

Where the socket is: the ``socket`` argument, else ``PRINTERD_SOCKET``, else the path of
the daemon's embedded default config (:func:`default_socket_path`).
"""

from __future__ import annotations

import http.client
import json
import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from types import EllipsisType
from typing import IO, Any
from urllib.parse import quote, urlencode

from printerd.daemon.jobs import TERMINAL_STATES

__all__ = ["Client", "ClientError", "ApiError", "DaemonUnreachable", "default_socket_path",
           "socket_path", "TERMINAL_JOB_STATES", "START_HINT"]

#: RFC 8011 job states after which a job never changes again (:mod:`printerd.daemon.jobs`).
TERMINAL_JOB_STATES = TERMINAL_STATES

#: How to get a daemon, for messages about not reaching one.
START_HINT = ("start it with `printerd serve` (or `systemctl start printerd`), "
              "or point --socket / PRINTERD_SOCKET at the socket it listens on")

_CHUNK = 1 << 16


class ClientError(Exception):
    """Base of the client's errors."""


class DaemonUnreachable(ClientError):
    """No daemon answers on the socket (absent, refusing, not permitted, or gone mid-request).

    The message says which socket, why, and how to start the daemon.
    """

    def __init__(self, path: str | os.PathLike, reason: str, hint: str = START_HINT) -> None:
        self.path, self.reason = os.fspath(path), reason
        super().__init__(f"printerd is not reachable at {self.path} ({reason}): {hint}")


class ApiError(ClientError):
    """The daemon refused the request: HTTP :attr:`status`, keyword :attr:`code`, one-line :attr:`message`."""

    def __init__(self, status: int, code: str, message: str) -> None:
        self.status, self.code, self.message = status, code, message
        super().__init__(message)


def default_socket_path() -> Path:
    """The socket path of the daemon's embedded default config (no config file given)."""
    from printerd.daemon.config import default_config

    return Path(default_config().socket)


def socket_path(path: str | os.PathLike | None = None) -> Path:
    """``path``, else ``$PRINTERD_SOCKET``, else :func:`default_socket_path`."""
    if path:
        return Path(path)
    env = os.environ.get("PRINTERD_SOCKET")
    if env:
        return Path(env)
    return default_socket_path()


class _UnixConnection(http.client.HTTPConnection):
    def __init__(self, path: str, timeout: float | None) -> None:
        super().__init__("printerd", timeout=timeout)  # the Host header; the socket is the address
        self._path = path

    def connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.settimeout(self.timeout)
            sock.connect(self._path)
        except BaseException:
            sock.close()
            raise
        self.sock = sock


def _body_length(body: Any) -> int | None:
    if isinstance(body, (bytes, bytearray)):
        return len(body)
    if isinstance(body, memoryview):
        return body.nbytes
    try:
        st = os.fstat(body.fileno())
    except (AttributeError, OSError, ValueError):
        return None
    if not (st.st_mode & 0o170000 == 0o100000):  # not a regular file: length unknown
        return None
    return st.st_size - body.tell()


class Client:
    """The printerd API over its Unix socket.

    Parameters
    ----------
    socket
        The socket's path; default :func:`socket_path` (``PRINTERD_SOCKET`` or the default).
    timeout
        Seconds to wait for the daemon on each call (connect, send, each read).

    Every method raises :class:`DaemonUnreachable` when no daemon answers and
    :class:`ApiError` when it refuses (``.status``, ``.code``, ``.message``).
    """

    def __init__(self, socket: str | os.PathLike | None = None, *, timeout: float | None = 60.0) -> None:
        self.path = socket_path(socket)
        self.timeout = timeout

    # ------------------------------------------------------------------ transport
    def _open(self, method: str, target: str, body: Any = None, headers: dict | None = None,
              timeout: float | None | EllipsisType = ...) -> tuple[_UnixConnection, http.client.HTTPResponse]:
        conn = _UnixConnection(os.fspath(self.path), self.timeout if timeout is ... else timeout)
        headers = dict(headers or {})
        try:
            try:
                conn.connect()
            except FileNotFoundError:
                raise DaemonUnreachable(self.path, "no such socket") from None
            except ConnectionRefusedError:
                raise DaemonUnreachable(self.path, "connection refused: nothing is listening") from None
            except PermissionError:
                raise DaemonUnreachable(
                    self.path, "permission denied",
                    "ask the administrator to add you to the socket's group "
                    "(or point --socket / PRINTERD_SOCKET at a socket you may use)") from None
            except socket.timeout:
                raise DaemonUnreachable(self.path, "timed out connecting") from None
            except OSError as exc:
                raise DaemonUnreachable(self.path, exc.strerror or str(exc)) from None
            try:
                if body is None:
                    conn.request(method, target, headers=headers)
                else:
                    length = _body_length(body)
                    if length is not None:
                        headers["Content-Length"] = str(length)
                    headers.setdefault("Content-Type", "application/octet-stream")
                    conn.putrequest(method, target, skip_accept_encoding=True)
                    for k, v in headers.items():
                        conn.putheader(k, v)
                    if length is None:
                        conn.putheader("Transfer-Encoding", "chunked")
                    conn.endheaders()
                    self._send_body(conn, body, chunked=length is None)
                response = conn.getresponse()
            except BrokenPipeError:
                # The daemon answered (413, 503, ...) and closed before taking the whole body.
                try:
                    response = conn.getresponse()
                except (OSError, http.client.HTTPException):
                    raise DaemonUnreachable(self.path, "connection lost while sending") from None
            except socket.timeout:
                raise DaemonUnreachable(self.path, f"no answer within {conn.timeout} s") from None
            except (OSError, http.client.HTTPException) as exc:
                raise DaemonUnreachable(self.path, f"connection lost: {exc or type(exc).__name__}") from None
        except BaseException:
            conn.close()
            raise
        return conn, response

    @staticmethod
    def _send_body(conn: _UnixConnection, body: Any, *, chunked: bool) -> None:
        if isinstance(body, (bytes, bytearray, memoryview)):
            view = memoryview(body).cast("B")
            for i in range(0, len(view), 1 << 20):
                conn.send(view[i:i + (1 << 20)])
            return
        while True:
            chunk = body.read(_CHUNK)
            if not chunk:
                break
            conn.send(f"{len(chunk):X}\r\n".encode() + chunk + b"\r\n" if chunked else chunk)
        if chunked:
            conn.send(b"0\r\n\r\n")

    def _read(self, response: http.client.HTTPResponse) -> Any:
        try:
            data = response.read()
        except socket.timeout:
            raise DaemonUnreachable(self.path, "timed out reading the answer") from None
        except (OSError, http.client.HTTPException) as exc:
            raise DaemonUnreachable(self.path, f"connection lost: {exc or type(exc).__name__}") from None
        try:
            value = json.loads(data) if data else None
        except ValueError:
            value = None
        if response.status >= 400:
            err = value.get("error") if isinstance(value, dict) else None
            if isinstance(err, dict):
                raise ApiError(response.status, str(err.get("code", "error")), str(err.get("message", "")))
            raise ApiError(response.status, "bad-response",
                           f"HTTP {response.status} {response.reason}: {data[:200]!r}")
        if value is None and data:
            raise ApiError(response.status, "bad-response", f"not JSON: {data[:200]!r}")
        return value

    def request(self, method: str, path: str, query: dict | None = None, body: Any = None) -> Any:
        """One call: ``method path?query`` with ``body``; the decoded JSON answer."""
        target = path
        if query:
            q = {k: v for k, v in query.items() if v is not None}
            if q:
                target += "?" + urlencode(q)
        conn, response = self._open(method, target, body)
        try:
            return self._read(response)
        finally:
            conn.close()

    # ------------------------------------------------------------------ printers
    def status(self) -> dict:
        """``GET /v1/status``: version, pid, uptime, queue length, printers."""
        return self.request("GET", "/v1/status")

    def printers(self) -> list[dict]:
        """``GET /v1/printers``."""
        return self.request("GET", "/v1/printers")["printers"]

    def printer(self, name: str) -> dict:
        """``GET /v1/printers/{name}``."""
        return self.request("GET", f"/v1/printers/{quote(name, safe='')}")

    def pause(self, name: str) -> dict:
        """``POST /v1/printers/{name}/pause`` (operator only): the printer."""
        return self.request("POST", f"/v1/printers/{quote(name, safe='')}/pause")

    def resume(self, name: str) -> dict:
        """``POST /v1/printers/{name}/resume`` (operator only): the printer."""
        return self.request("POST", f"/v1/printers/{quote(name, safe='')}/resume")

    # ------------------------------------------------------------------ jobs
    def submit(self, document: bytes | bytearray | memoryview | IO[bytes], *, printer: str | None = None,
               title: str | None = None, hold: bool = False, user: str | None = None,
               origin: str | None = None) -> dict:
        """``POST /v1/jobs``: queue ``document`` (its bytes, or a binary file to stream); the Job.

        The answer comes once the daemon has the document on disk and the job in its journal.
        ``user`` (the requesting user) is believed only from root and lp.
        """
        query = {"printer": printer, "title": title, "hold": "1" if hold else None, "user": user,
                 "origin": origin}
        return self.request("POST", "/v1/jobs", query, body=document)

    def jobs(self, *, all: bool = False, printer: str | None = None) -> list[dict]:  # noqa: A002 - the API's name
        """``GET /v1/jobs``: the queue (``all``: finished jobs too)."""
        return self.request("GET", "/v1/jobs", {"all": "1" if all else None, "printer": printer})["jobs"]

    def job(self, job_id: int) -> dict:
        """``GET /v1/jobs/{id}``."""
        return self.request("GET", f"/v1/jobs/{int(job_id)}")

    def cancel(self, job_id: int) -> dict:
        """``POST /v1/jobs/{id}/cancel``: the job."""
        return self.request("POST", f"/v1/jobs/{int(job_id)}/cancel")

    def hold(self, job_id: int) -> dict:
        """``POST /v1/jobs/{id}/hold``: the job."""
        return self.request("POST", f"/v1/jobs/{int(job_id)}/hold")

    def release(self, job_id: int) -> dict:
        """``POST /v1/jobs/{id}/release``: the job."""
        return self.request("POST", f"/v1/jobs/{int(job_id)}/release")

    # ------------------------------------------------------------------ events
    def events(self, *, job: int | None = None, printer: str | None = None,
               heartbeats: bool = False) -> Iterator[dict]:
        """``GET /v1/events``: the current state, then each change, as dicts.

        With ``job``, the iteration ends after that job's terminal state. Heartbeats (sent
        while nothing happens) are skipped unless ``heartbeats``. A daemon silent for four
        heartbeat periods counts as gone (:class:`DaemonUnreachable`).
        """
        query = {k: v for k, v in (("job", job), ("printer", printer)) if v is not None}
        target = "/v1/events" + ("?" + urlencode(query) if query else "")
        conn, response = self._open("GET", target, timeout=60.0 if self.timeout is not None else None)
        try:
            if response.status >= 400:
                self._read(response)
            while True:
                try:
                    line = response.readline()
                except socket.timeout:
                    raise DaemonUnreachable(self.path, "the event stream went silent") from None
                except (OSError, http.client.HTTPException) as exc:
                    raise DaemonUnreachable(self.path, f"event stream lost: {exc or type(exc).__name__}") from None
                if not line:
                    return
                line = line.strip()
                if not line:
                    continue
                try:
                    event = json.loads(line)
                except ValueError:
                    raise ApiError(response.status, "bad-response", f"event stream line is not JSON: {line[:200]!r}") from None
                if event.get("type") == "heartbeat" and not heartbeats:
                    continue
                yield event
        finally:
            conn.close()

    def wait(self, job_id: int, on_event: Callable[[dict], None] | None = None) -> dict:
        """Follow job ``job_id`` until it is canceled, aborted or completed; its last state.

        ``on_event(event)`` sees every event of the job (progress, state changes).
        """
        while True:
            last = None
            for event in self.events(job=job_id):
                if event.get("type") != "job":
                    continue
                last = event["job"]
                if on_event is not None:
                    on_event(event)
                if last.get("state") in TERMINAL_JOB_STATES:
                    return last
            # The stream ended without a terminal state (the daemon restarting): ask again.
            last = self.job(job_id)
            if last.get("state") in TERMINAL_JOB_STATES:
                return last
