"""IPP operations (RFC 8011, PWG 5100.11, PWG 5100.14) on the engine's jobs and printers.

:class:`IppService` answers one decoded request with one response. Every job operation is an
:class:`printerd.daemon.engine.Engine` call (submit, create + add_document, job, jobs,
cancel, hold, release, printer); the job ids, states and reasons in the answers are the
engine's own, so a job printed over IPP is the same job ``printerctl`` shows.

Who is asking: IPP over TCP carries no credentials, only ``requesting-user-name``; a job
submitted over IPP belongs to that name, and job operations (Cancel-Job, Hold-Job,
Release-Job, Send-Document, Close-Job) by another name are refused with
``client-error-not-authorized``. Operators act on anyone's job through the local API socket
(``printerctl``), where the kernel says who they are.
"""

from __future__ import annotations

import asyncio
import logging
import os
import pwd
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from printerd.daemon.errors import BadRequest, Conflict, EngineError, NotFound, TooLarge, Unavailable
from printerd.daemon.jobs import TERMINAL_STATES
from printerd.daemon.service import PrintService

from . import attributes as A
from .encoding import Attribute, Group, Message, Tag
from .formats import FormatError, decompress, to_svbrdf

__all__ = ["Status", "IppService", "IppRefusal"]

log = logging.getLogger("printerd.ipp")

#: Seconds a Create-Job job waits for its document (``multiple-operation-time-out``).
INCOMING_TIMEOUT = 300.0


class Status:
    """IPP status codes (RFC 8011 section 5.4.15 and the IANA registry)."""

    OK = 0x0000
    OK_IGNORED = 0x0001
    BAD_REQUEST = 0x0400
    FORBIDDEN = 0x0401
    NOT_AUTHORIZED = 0x0403
    NOT_POSSIBLE = 0x0404
    NOT_FOUND = 0x0406
    TOO_LARGE = 0x0408
    DOCUMENT_FORMAT_NOT_SUPPORTED = 0x040A
    ATTRIBUTES_NOT_SUPPORTED = 0x040B
    CHARSET_NOT_SUPPORTED = 0x040D
    COMPRESSION_NOT_SUPPORTED = 0x040F
    COMPRESSION_ERROR = 0x0410
    DOCUMENT_FORMAT_ERROR = 0x0411
    INTERNAL_ERROR = 0x0500
    OPERATION_NOT_SUPPORTED = 0x0501
    SERVICE_UNAVAILABLE = 0x0502
    VERSION_NOT_SUPPORTED = 0x0503
    NOT_ACCEPTING = 0x0506
    MULTIPLE_DOCUMENTS = 0x0509


class IppRefusal(Exception):
    """An operation refused with ``status``; ``unsupported`` attributes go in their own group."""

    def __init__(self, status: int, message: str, unsupported: list[Attribute] | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.unsupported = status, message, unsupported or []


def _engine_status(exc: EngineError) -> int:
    if isinstance(exc, NotFound):
        return Status.NOT_FOUND
    if isinstance(exc, Conflict):
        return Status.NOT_POSSIBLE
    if isinstance(exc, TooLarge):
        return Status.TOO_LARGE
    if isinstance(exc, Unavailable):
        return Status.NOT_ACCEPTING
    if isinstance(exc, BadRequest):
        return Status.BAD_REQUEST
    return Status.INTERNAL_ERROR


@dataclass
class _Created:
    """What a Create-Job said that its Send-Document needs (kept in memory only)."""

    finish: str
    media_mm: tuple[float, float]
    when: float = field(default_factory=time.time)


def _daemon_user() -> tuple[int, str]:
    uid = os.getuid()
    try:
        return uid, pwd.getpwuid(uid).pw_name
    except KeyError:
        return uid, str(uid)


class IppService:
    """The IPP side of one daemon: ``await service.handle(request, printer, ...)``.

    Parameters
    ----------
    engine : PrintService
    config : Config
        Read through ``engine.config`` at each request, so a SIGHUP reload is seen.
    """

    def __init__(self, engine: PrintService) -> None:
        self.engine = engine
        self.started = time.time()
        self.config_changed = self.started
        self._state_changed: dict[str, tuple[float, tuple]] = {}
        self._created: dict[int, _Created] = {}
        self._convert = asyncio.Semaphore(2)
        self._unsubscribe: Callable[[], None] | None = None

    # --- life -------------------------------------------------------------------------------
    def start(self) -> None:
        self._unsubscribe = self.engine.subscribe(self._event)

    def stop(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()

    def _event(self, event: dict) -> None:
        if event.get("type") == "printer":
            p = event["printer"]
            key = (p["state"], tuple(p["state_reasons"]))
            old = self._state_changed.get(p["name"])
            if old is None or old[1] != key:
                self._state_changed[p["name"]] = (time.time(), key)

    async def sweep(self) -> None:
        """Cancel Create-Job jobs whose document did not come within the time-out."""
        jobs = await asyncio.to_thread(self.engine.jobs)
        now = time.time()
        for job in jobs:
            if job["state"] == "pending-held" and "job-incoming" in job["state_reasons"] \
                    and now - job["created"] > INCOMING_TIMEOUT:
                log.info("job %d: no document within %d s of Create-Job; canceled", job["id"], INCOMING_TIMEOUT)
                try:
                    await asyncio.to_thread(self.engine.cancel, job["id"])
                except EngineError:
                    pass
                self._created.pop(job["id"], None)

    # --- helpers ----------------------------------------------------------------------------
    @staticmethod
    def _response(req: Message, status: int, message: str = "") -> Message:
        resp = Message(version=req.version if req.version[0] in (1, 2) else (2, 0), code=status,
                       request_id=req.request_id)
        g = resp.new_group(Tag.OPERATION)
        g.add("attributes-charset", Tag.CHARSET, "utf-8")
        g.add("attributes-natural-language", Tag.LANGUAGE, "en")
        if message:
            g.add("status-message", Tag.TEXT, message[:255])
        return resp

    def refusal(self, req: Message, exc: IppRefusal) -> Message:
        resp = self._response(req, exc.status, exc.message)
        if exc.unsupported:
            resp.new_group(Tag.UNSUPPORTED_GROUP).attributes.extend(exc.unsupported)
        return resp

    @staticmethod
    def _op_attr(req: Message, name: str) -> Attribute | None:
        g = req.group(Tag.OPERATION)
        return g.get(name) if g is not None else None

    def _op_value(self, req: Message, name: str, tags: tuple[int, ...], default: Any = None) -> Any:
        a = self._op_attr(req, name)
        if a is None:
            return default
        if len(a.values) != 1 or a.tag not in tags:
            raise IppRefusal(Status.BAD_REQUEST, f"{name}: one value of the right syntax is wanted",
                             [Attribute(name, a.tag, a.values, a.tags)])
        return a.value

    def _user(self, req: Message) -> str:
        user = self._op_value(req, "requesting-user-name", (Tag.NAME, Tag.NAME_LANG), "anonymous")
        user = user[1] if isinstance(user, tuple) else user
        return "".join(c for c in user if c.isprintable())[:255] or "anonymous"

    def printer_uri(self, host: str, name: str) -> str:
        return f"ipp://{host}/ipp/print/{name}"

    async def _job(self, req: Message, printer: str) -> dict:
        job_id = self._op_value(req, "job-id", (Tag.INTEGER,))
        if job_id is None:
            uri = self._op_value(req, "job-uri", (Tag.URI,))
            if uri is None:
                raise IppRefusal(Status.BAD_REQUEST, "job-id or job-uri is required")
            tail = uri.rstrip("/").rsplit("/", 1)[-1]
            if not tail.isdigit():
                raise IppRefusal(Status.NOT_FOUND, f"job-uri {uri!r} names no job")
            job_id = int(tail)
        try:
            job = await asyncio.to_thread(self.engine.job, job_id)
        except NotFound:
            raise IppRefusal(Status.NOT_FOUND, f"no job {job_id}") from None
        if job["printer"] != printer:
            raise IppRefusal(Status.NOT_FOUND, f"job {job_id} is not a job of printer {printer}")
        return job

    def _authorize(self, req: Message, job: dict, what: str) -> None:
        user = self._user(req)
        if user != job["requesting_user"]:
            raise IppRefusal(Status.NOT_AUTHORIZED,
                             f"job {job['id']} belongs to {job['requesting_user']}; {user} may not {what} it "
                             "(operators: printerctl on the local socket)")

    # --- the dispatcher ---------------------------------------------------------------------
    async def handle(self, req: Message, printer: str, host: str, *, decoded_by_http: bool = False,
                     peer: str = "") -> Message:
        """The response to ``req`` sent to ``/ipp/print/<printer>``."""
        try:
            return await self._handle(req, printer, host, decoded_by_http)
        except IppRefusal as exc:
            log.debug("%s: refused 0x%04x: %s", peer, exc.status, exc.message)
            return self.refusal(req, exc)
        except EngineError as exc:
            return self._response(req, _engine_status(exc), exc.message)

    async def _handle(self, req: Message, printer: str, host: str, decoded_by_http: bool) -> Message:
        if req.version[0] not in (1, 2):
            raise IppRefusal(Status.VERSION_NOT_SUPPORTED, f"IPP version {req.version[0]}.{req.version[1]} "
                                                           "is not supported (1.1, 2.0)")
        if req.request_id <= 0:
            raise IppRefusal(Status.BAD_REQUEST, "request-id must be positive")
        ops = req.groups[0] if req.groups else None
        if ops is None or ops.tag != Tag.OPERATION:
            raise IppRefusal(Status.BAD_REQUEST, "the first group must be the operation attributes")
        if len([g for g in req.groups if g.tag == Tag.OPERATION]) > 1:
            raise IppRefusal(Status.BAD_REQUEST, "more than one operation attributes group")
        names = [a.name for a in ops.attributes[:2]]
        if names != ["attributes-charset", "attributes-natural-language"]:
            raise IppRefusal(Status.BAD_REQUEST, "the operation attributes must start with attributes-charset "
                                                 "and attributes-natural-language")
        charset, lang = ops.attributes[0], ops.attributes[1]
        if charset.tag != Tag.CHARSET or len(charset.values) != 1 or lang.tag != Tag.LANGUAGE \
                or len(lang.values) != 1:
            raise IppRefusal(Status.BAD_REQUEST, "attributes-charset/attributes-natural-language: bad syntax")
        if charset.value.lower() not in ("utf-8", "us-ascii"):
            raise IppRefusal(Status.CHARSET_NOT_SUPPORTED, f"charset {charset.value!r} is not supported",
                             [Attribute("attributes-charset", Tag.CHARSET, [charset.value])])
        for g in req.groups:
            seen: set[str] = set()
            for a in g.attributes:
                if a.name in seen:
                    raise IppRefusal(Status.BAD_REQUEST, f"{a.name} appears twice in one group")
                seen.add(a.name)
        uri = self._op_attr(req, "printer-uri")
        if uri is None and self._op_attr(req, "job-uri") is None:
            raise IppRefusal(Status.BAD_REQUEST, "printer-uri is required")
        if uri is not None and (uri.tag != Tag.URI or len(uri.values) != 1):
            raise IppRefusal(Status.BAD_REQUEST, "printer-uri: one uri value")
        try:
            await asyncio.to_thread(self.engine.printer, printer)
        except NotFound:
            raise IppRefusal(Status.NOT_FOUND, f"no printer {printer!r}") from None
        op = {v: k for k, v in A.OPERATIONS.items()}.get(req.code)
        if op is None:
            raise IppRefusal(Status.OPERATION_NOT_SUPPORTED, f"operation 0x{req.code:04x} is not supported")
        method = getattr(self, "op_" + op.lower().replace("-", "_"))
        return await method(req, printer, host, decoded_by_http)

    # --- printer operations -----------------------------------------------------------------
    def _requested(self, req: Message) -> set[str] | None:
        a = self._op_attr(req, "requested-attributes")
        if a is None:
            return None
        if a.tag != Tag.KEYWORD:
            raise IppRefusal(Status.BAD_REQUEST, "requested-attributes: keywords")
        names = set(a.values)
        return None if "all" in names else names

    @staticmethod
    def _filter(group: Group, wanted: set[str] | None, kinds: dict[str, Callable[[str], bool]]) -> Group:
        if wanted is None:
            return group
        out = Group(group.tag)
        for attr in group.attributes:
            if attr.name in wanted or any(k in wanted and test(attr.name) for k, test in kinds.items()):
                out.attributes.append(attr)
        return out

    async def _printer_group(self, printer: str, host: str) -> Group:
        p = await asyncio.to_thread(self.engine.printer, printer)
        cfg = self.engine.config
        uris = [self.printer_uri(host, printer)]
        changed = self._state_changed.get(printer, (self.started, ()))[0]
        return A.printer_attributes(p, uri=uris[0], uris=uris, spool=str(cfg.spool), started=self.started,
                                    now=time.time(), state_changed=changed, config_changed=self.config_changed,
                                    queued=int(p.get("queued_jobs", 0)) + (p.get("current_job") is not None))

    async def op_get_printer_attributes(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        fmt = self._op_value(req, "document-format", (Tag.MIME_TYPE,))
        if fmt is not None and fmt not in A.DOCUMENT_FORMATS:
            raise IppRefusal(Status.ATTRIBUTES_NOT_SUPPORTED, f"document-format {fmt!r} is not supported",
                             [Attribute("document-format", Tag.MIME_TYPE, [fmt])])
        group = await self._printer_group(printer, host)
        template = lambda n: n.endswith(("-default", "-supported", "-ready", "-preferred")) \
            and not n.startswith(("printer-", "operations", "ipp-", "charset", "uri-"))  # noqa: E731
        wanted = self._requested(req)
        group = self._filter(group, wanted, {
            "printer-description": lambda n: n != "media-col-database" or "media-col-database" in (wanted or ()),
            "job-template": template, "media-col-database": lambda n: n == "media-col-database"})
        resp = self._response(req, Status.OK)
        resp.groups.append(group)
        return resp

    async def op_identify_printer(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        actions = self._op_attr(req, "identify-actions")
        if actions is not None and not set(actions.values) <= {"sound", "display", "flash", "speak"}:
            raise IppRefusal(Status.ATTRIBUTES_NOT_SUPPORTED, "identify-actions: sound or display",
                             [actions])
        message = self._op_value(req, "message", (Tag.TEXT, Tag.TEXT_LANG), "")
        log.warning("identify-printer %s from %s: %s", printer, self._user(req), message or "(no message)")
        return self._response(req, Status.OK)

    # --- job template -----------------------------------------------------------------------
    def _job_template(self, req: Message) -> tuple[dict[str, Any], list[Attribute]]:
        """The job attributes printerd uses, and the ones it does not support."""
        out: dict[str, Any] = {"finish": "matte", "media": A.MEDIA_DEFAULT, "hold": False}
        bad: list[Attribute] = []
        g = req.group(Tag.JOB)
        ops = req.group(Tag.OPERATION)
        attrs = list(g.attributes if g is not None else [])
        for name in ("job-name", "document-name", "ipp-attribute-fidelity"):
            a = ops.get(name) if ops is not None else None
            if a is not None:
                out[name] = a.value[1] if isinstance(a.value, tuple) else a.value
        quality_set = False
        for a in attrs:
            v = a.value
            ok = len(a.values) == 1
            if a.name == "media":
                ok = ok and a.tag in (Tag.KEYWORD, Tag.NAME) and v in A.MEDIA
                if ok:
                    out["media"] = v
            elif a.name == "media-col":
                ok = ok and a.tag == Tag.BEG_COLLECTION
                if ok:
                    size = a.member("media-size")
                    key = a.member("media-key")
                    if key is not None and key.value in A.MEDIA:
                        out["media"] = key.value
                    elif size is not None and size.tag == Tag.BEG_COLLECTION:
                        x, y = size.member("x-dimension"), size.member("y-dimension")
                        dims = (x.value if x else None, y.value if y else None)
                        match = [k for k, d in A.MEDIA.items() if d == dims]
                        ok = bool(match)
                        if ok:
                            out["media"] = match[0]
            elif a.name == "printerd-finish":
                ok = ok and a.tag == Tag.KEYWORD and v in A.FINISHES
                if ok:
                    out["finish"], quality_set = v, True
            elif a.name == "print-quality":
                ok = ok and a.tag == Tag.ENUM and v in (3, 4, 5)
                if ok and not quality_set:
                    out["finish"] = "gloss" if v == 5 else "matte"
            elif a.name == "copies":
                ok = ok and a.tag == Tag.INTEGER and v == 1
            elif a.name == "sides":
                ok = ok and v == "one-sided"
            elif a.name == "job-hold-until":
                ok = ok and a.tag in (Tag.KEYWORD, Tag.NAME) and v in ("no-hold", "indefinite")
                if ok:
                    out["hold"] = v == "indefinite"
            elif a.name == "orientation-requested":
                ok = ok and a.tag == Tag.ENUM and v in (3, 4, 5, 6)
            elif a.name == "print-color-mode":
                ok = ok and v in ("auto", "color", "monochrome")
            elif a.name == "print-content-optimize":
                ok = ok and v in ("auto", "photo", "graphic")
            elif a.name == "print-rendering-intent":
                ok = ok and v in ("auto", "perceptual")
            elif a.name == "printer-resolution":
                ok = ok and a.tag == Tag.RESOLUTION  # any: the pipeline prints at the printer's dpi
            elif a.name in ("job-priority",):
                ok = ok and a.tag == Tag.INTEGER and 1 <= v <= 100
            elif a.name in ("finishings",):
                ok = a.tag == Tag.ENUM and set(a.values) == {3}
            elif a.name in ("output-bin",):
                ok = ok and v == "face-up"
            elif a.name in ("job-sheets",):
                ok = ok and v == "none"
            else:
                ok = False
            if not ok:
                bad.append(Attribute(a.name, a.tag, a.values, a.tags))
        if bad and out.get("ipp-attribute-fidelity") is True:
            raise IppRefusal(Status.ATTRIBUTES_NOT_SUPPORTED,
                             "not supported: " + ", ".join(a.name for a in bad), bad)
        w, h = A.MEDIA[out["media"]]
        out["media_mm"] = (w / 100.0, h / 100.0)
        return out, bad

    def _document_format(self, req: Message) -> str:
        fmt = self._op_value(req, "document-format", (Tag.MIME_TYPE,), "application/octet-stream")
        if fmt not in A.DOCUMENT_FORMATS:
            raise IppRefusal(Status.DOCUMENT_FORMAT_NOT_SUPPORTED, f"document-format {fmt!r} is not supported",
                             [Attribute("document-format", Tag.MIME_TYPE, [fmt])])
        return fmt

    def _compression(self, req: Message) -> str:
        comp = self._op_value(req, "compression", (Tag.KEYWORD,), "none")
        if comp not in ("none", "gzip", "deflate"):
            raise IppRefusal(Status.COMPRESSION_NOT_SUPPORTED, f"compression {comp!r} is not supported",
                             [Attribute("compression", Tag.KEYWORD, [comp])])
        return comp

    async def _document(self, req: Message, printer: str, fmt: str, comp: str, decoded_by_http: bool,
                        template: dict[str, Any]) -> bytes:
        cfg = self.engine.config
        data = req.data
        if not decoded_by_http:
            try:
                data = decompress(data, comp, cfg.max_document_bytes)
            except FormatError as exc:
                raise IppRefusal(Status.COMPRESSION_ERROR, str(exc)) from None
        if not data:
            raise IppRefusal(Status.BAD_REQUEST, "no document data after the attributes")
        if len(data) > cfg.max_document_bytes:
            raise IppRefusal(Status.TOO_LARGE, f"the document is over max-document-size ({cfg.max_document_bytes})")
        try:
            dpi = cfg.printer(printer).dpi
        except KeyError:
            raise IppRefusal(Status.NOT_FOUND, f"no printer {printer!r}") from None
        title = template.get("job-name") or template.get("document-name") or ""
        async with self._convert:
            try:
                doc, _kind = await asyncio.to_thread(to_svbrdf, data, fmt, media_mm=template["media_mm"],
                                                     printer_dpi=dpi, finish=template["finish"], title=title)
            except FormatError as exc:
                raise IppRefusal(Status.DOCUMENT_FORMAT_ERROR, str(exc)) from None
        return doc

    def _job_response(self, req: Message, job: dict, host: str, bad: list[Attribute]) -> Message:
        resp = self._response(req, Status.OK_IGNORED if bad else Status.OK)
        if bad:
            resp.new_group(Tag.UNSUPPORTED_GROUP).attributes.extend(bad)
        full = self._job_group(job, host)
        g = resp.new_group(Tag.JOB)
        for name in ("job-id", "job-uri", "job-state", "job-state-reasons", "job-state-message"):
            a = full.get(name)
            if a is not None:
                g.attributes.append(a)
        return resp

    def _job_group(self, job: dict, host: str) -> Group:
        return A.job_attributes(job, printer_uri=self.printer_uri(host, job["printer"]),
                                spool=str(self.engine.config.spool), started=self.started, now=time.time())

    def _title(self, template: dict[str, Any]) -> str:
        return str(template.get("job-name") or template.get("document-name") or "")[:1024]

    # --- job creation -----------------------------------------------------------------------
    async def op_validate_job(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        self._document_format(req)
        self._compression(req)
        _t, bad = self._job_template(req)
        resp = self._response(req, Status.OK_IGNORED if bad else Status.OK)
        if bad:
            resp.new_group(Tag.UNSUPPORTED_GROUP).attributes.extend(bad)
        return resp

    async def op_print_job(self, req: Message, printer: str, host: str, decoded: bool) -> Message:
        fmt = self._document_format(req)
        comp = self._compression(req)
        template, bad = self._job_template(req)
        user = self._user(req)
        doc = await self._document(req, printer, fmt, comp, decoded, template)
        uid, name = _daemon_user()
        job = await asyncio.to_thread(self.engine.submit, doc, printer=printer, title=self._title(template),
                                      hold=template["hold"], owner_uid=uid, owner=name, requesting_user=user,
                                      origin="ipp")
        log.info("job %d: Print-Job from %s (%s, %d bytes)", job["id"], user, fmt, len(req.data))
        return self._job_response(req, job, host, bad)

    async def op_create_job(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        template, bad = self._job_template(req)
        user = self._user(req)
        uid, name = _daemon_user()
        job = await asyncio.to_thread(self.engine.create, printer=printer, title=self._title(template),
                                      owner_uid=uid, owner=name, requesting_user=user, origin="ipp")
        self._created[job["id"]] = _Created(template["finish"], template["media_mm"])
        log.info("job %d: Create-Job from %s", job["id"], user)
        return self._job_response(req, job, host, bad)

    async def op_send_document(self, req: Message, printer: str, host: str, decoded: bool) -> Message:
        job = await self._job(req, printer)
        self._authorize(req, job, "send a document to")
        last = self._op_value(req, "last-document", (Tag.BOOLEAN,))
        if last is None:
            raise IppRefusal(Status.BAD_REQUEST, "last-document is required")
        fmt = self._document_format(req)
        comp = self._compression(req)
        if job["state"] in TERMINAL_STATES:
            raise IppRefusal(Status.NOT_POSSIBLE, f"job {job['id']} is {job['state']}")
        if "job-incoming" not in job["state_reasons"]:
            raise IppRefusal(Status.MULTIPLE_DOCUMENTS, f"job {job['id']} has its document already "
                                                        "(one document per job)")
        if not req.data:
            if last:  # no document at all: the job ends with nothing to print
                await asyncio.to_thread(self.engine.cancel, job["id"])
                self._created.pop(job["id"], None)
                job = await asyncio.to_thread(self.engine.job, job["id"])
            return self._job_response(req, job, host, [])
        created = self._created.get(job["id"])
        template, bad = self._job_template(req)
        if created is not None:
            template.update(finish=created.finish, media_mm=created.media_mm)
        template.setdefault("job-name", job["title"])
        doc = await self._document(req, printer, fmt, comp, decoded, template)
        job = await asyncio.to_thread(self.engine.add_document, job["id"], doc)
        self._created.pop(job["id"], None)
        log.info("job %d: Send-Document (%s, %d bytes)", job["id"], fmt, len(req.data))
        return self._job_response(req, job, host, bad)

    async def op_close_job(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        job = await self._job(req, printer)
        self._authorize(req, job, "close")
        if "job-incoming" in job["state_reasons"] and job["state"] not in TERMINAL_STATES:
            await asyncio.to_thread(self.engine.cancel, job["id"])  # closed without a document
            self._created.pop(job["id"], None)
            job = await asyncio.to_thread(self.engine.job, job["id"])
        return self._job_response(req, job, host, [])

    # --- job operations ---------------------------------------------------------------------
    async def op_cancel_job(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        job = await self._job(req, printer)
        self._authorize(req, job, "cancel")
        if job["state"] in TERMINAL_STATES:
            raise IppRefusal(Status.NOT_POSSIBLE, f"job {job['id']} is already {job['state']}")
        await asyncio.to_thread(self.engine.cancel, job["id"])
        self._created.pop(job["id"], None)
        return self._response(req, Status.OK)

    async def op_cancel_my_jobs(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        user = self._user(req)
        ids = self._op_attr(req, "job-ids")
        jobs = await asyncio.to_thread(self.engine.jobs, False, printer)
        mine = [j for j in jobs if j["requesting_user"] == user]
        if ids is not None:
            wanted = set(ids.values)
            others = [j["id"] for j in jobs if j["id"] in wanted and j["requesting_user"] != user]
            if others:
                raise IppRefusal(Status.NOT_AUTHORIZED, f"jobs {others} are not {user}'s")
            mine = [j for j in mine if j["id"] in wanted]
        for j in mine:
            try:
                await asyncio.to_thread(self.engine.cancel, j["id"])
            except Conflict:
                pass
        return self._response(req, Status.OK)

    async def op_hold_job(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        job = await self._job(req, printer)
        self._authorize(req, job, "hold")
        await asyncio.to_thread(self.engine.hold, job["id"])
        return self._response(req, Status.OK)

    async def op_release_job(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        job = await self._job(req, printer)
        self._authorize(req, job, "release")
        await asyncio.to_thread(self.engine.release, job["id"])
        return self._response(req, Status.OK)

    _JOB_KINDS: dict[str, Callable[[str], bool]] = {
        "job-description": lambda n: n not in ("job-state", "job-state-reasons", "job-state-message"),
        "job-status": lambda n: n.startswith(("job-state", "time-at", "date-time-at", "job-id", "job-uri",
                                              "job-impressions", "job-k-octets", "number-of")),
        "job-template": lambda n: n in A.JOB_TEMPLATE,
    }

    async def op_get_job_attributes(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        job = await self._job(req, printer)
        resp = self._response(req, Status.OK)
        resp.groups.append(self._filter(self._job_group(job, host), self._requested(req), self._JOB_KINDS))
        return resp

    async def op_get_jobs(self, req: Message, printer: str, host: str, _d: bool) -> Message:
        which = self._op_value(req, "which-jobs", (Tag.KEYWORD,), "not-completed")
        if which not in ("completed", "not-completed", "all"):
            raise IppRefusal(Status.ATTRIBUTES_NOT_SUPPORTED, f"which-jobs {which!r} is not supported",
                             [Attribute("which-jobs", Tag.KEYWORD, [which])])
        limit = self._op_value(req, "limit", (Tag.INTEGER,), 0)
        if limit < 0:
            raise IppRefusal(Status.BAD_REQUEST, "limit must not be negative")
        my_jobs = self._op_value(req, "my-jobs", (Tag.BOOLEAN,), False)
        jobs = await asyncio.to_thread(self.engine.jobs, which != "not-completed", printer)
        if which == "completed":
            jobs = [j for j in jobs if j["state"] in TERMINAL_STATES]
            jobs.sort(key=lambda j: -j["id"])  # the most recent first
        if my_jobs:
            user = self._user(req)
            jobs = [j for j in jobs if j["requesting_user"] == user]
        if limit:
            jobs = jobs[:limit]
        wanted = self._requested(req)
        if wanted is None and self._op_attr(req, "requested-attributes") is None:
            wanted = {"job-id", "job-uri"}
        resp = self._response(req, Status.OK)
        for j in jobs:
            resp.groups.append(self._filter(self._job_group(j, host), wanted, self._JOB_KINDS))
        return resp
