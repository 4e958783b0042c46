"""Printer and job attributes (RFC 8011, PWG 5100.12, PWG 5100.14) from the engine's objects.

Nothing here keeps state of its own: a printer's attributes are computed from the engine's
Printer dict (``docs/api.md``: state, reasons from the device's conditions, inks) and its
config; a job's from the engine's Job dict, whose states and reasons already are IPP's.
"""

from __future__ import annotations

import datetime as _dt
import uuid
from typing import Any

from printerd.daemon.jobs import JobState

from .encoding import Attribute, Group, Tag, collection

__all__ = ["PRINTER_STATES", "JOB_STATES", "OPERATIONS", "DOCUMENT_FORMATS", "MEDIA", "PWG_RASTER_RESOLUTIONS",
           "PWG_RASTER_TYPES", "FINISHES", "printer_uuid", "job_uuid", "printer_attributes", "job_attributes",
           "JOB_TEMPLATE", "JOB_DESCRIPTION"]

PRINTER_STATES = {"idle": 3, "processing": 4, "stopped": 5}
JOB_STATES = {s.value: s.ipp_enum for s in JobState}

#: operation name -> operation id (RFC 8011 section 5.4.15, PWG 5100.11, 5100.13).
OPERATIONS = {"Print-Job": 0x0002, "Validate-Job": 0x0004, "Create-Job": 0x0005, "Send-Document": 0x0006,
              "Cancel-Job": 0x0008, "Get-Job-Attributes": 0x0009, "Get-Jobs": 0x000A,
              "Get-Printer-Attributes": 0x000B, "Hold-Job": 0x000C, "Release-Job": 0x000D,
              "Cancel-My-Jobs": 0x0039, "Close-Job": 0x003B, "Identify-Printer": 0x003C}

SVBRDF = "application/vnd.printerd.svbrdf+zip"
DOCUMENT_FORMATS = ("application/octet-stream", SVBRDF, "image/jpeg", "image/png", "image/pwg-raster")

#: PWG 5101.1 self-describing media names, (width, length) in hundredths of mm.
MEDIA = {"na_letter_8.5x11in": (21590, 27940), "iso_a4_210x297mm": (21000, 29700),
         "na_index-4x6_4x6in": (10160, 15240), "iso_a6_105x148mm": (10500, 14800)}
MEDIA_DEFAULT = "na_letter_8.5x11in"
MEDIA_TYPES = ("stationery", "photographic-glossy")

#: What PWG raster documents may be (the pipeline resamples them to the printer's dpi).
PWG_RASTER_RESOLUTIONS = (150, 300)
PWG_RASTER_TYPES = ("sgray_8", "srgb_8")

#: ``printerd-finish`` keywords: how an image's pixels are printed (a diffuse material with
#: this roughness); ``print-quality`` draft/normal pick matte, high picks gloss.
FINISHES = {"matte": 0.8, "gloss": 0.15}

JOB_TEMPLATE = ("copies", "finishings", "media", "media-col", "orientation-requested", "output-bin",
                "print-color-mode", "print-content-optimize", "print-quality", "print-rendering-intent",
                "printer-resolution", "sides", "printerd-finish")
JOB_DESCRIPTION = ("job-name", "job-priority", "job-hold-until")

_MARGIN = 0  # borderless: the printer lays dots to the page edge


def printer_uuid(name: str, spool: str) -> str:
    """A stable ``urn:uuid:`` for printer ``name`` of the daemon with this spool (RFC 4122 v5)."""
    return "urn:uuid:" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"printerd:{spool}:{name}"))


def job_uuid(printer: str, spool: str, job_id: int) -> str:
    return "urn:uuid:" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"printerd:{spool}:{printer}:job:{job_id}"))


def _media_col(key: str, source: str = "main", mtype: str = "stationery") -> list[Attribute]:
    w, h = MEDIA[key]
    return collection([
        ("media-key", Tag.KEYWORD, key),
        ("media-size", Tag.BEG_COLLECTION, [collection([("x-dimension", Tag.INTEGER, w),
                                                        ("y-dimension", Tag.INTEGER, h)])]),
        ("media-bottom-margin", Tag.INTEGER, _MARGIN), ("media-left-margin", Tag.INTEGER, _MARGIN),
        ("media-right-margin", Tag.INTEGER, _MARGIN), ("media-top-margin", Tag.INTEGER, _MARGIN),
        ("media-source", Tag.KEYWORD, source), ("media-type", Tag.KEYWORD, mtype),
    ])


def _supply(ink: dict[str, Any], index: int) -> bytes:
    level = ink["level"] if ink["level"] is not None else -2  # -2: unknown (RFC 3805)
    color = ink.get("color", "#808080")
    return (f"index={index};class=supplyThatIsConsumed;type={ink.get('type', 'ribbon')};unit=percent;"
            f"maxcapacity=100;level={level};colorantname={ink['name']};").encode("ascii", "replace") \
        + ("coloranttonality=128;" if color else "").encode()


class _Times:
    """The printer's up time (integer seconds since the daemon started) and its clock."""

    def __init__(self, started: float, now: float) -> None:
        self.started, self.now = started, now

    def up(self, t: float | None = None) -> int:
        return max(1, int((self.now if t is None else t) - self.started) + 1)

    @staticmethod
    def date(t: float) -> _dt.datetime:
        return _dt.datetime.fromtimestamp(t, _dt.timezone.utc)


def printer_attributes(printer: dict[str, Any], *, uri: str, uris: list[str], spool: str, started: float,
                       now: float, state_changed: float, config_changed: float, queued: int) -> Group:
    """Every printer description and status attribute of ``printer`` (an engine Printer dict).

    ``uri`` is the printer URI the request named (``printer-uri-supported`` lists ``uris``).
    """
    g = Group(Tag.PRINTER)
    add = g.add
    times = _Times(started, now)
    name = printer["name"]
    dpi = int(printer["dpi"])
    # The engine's reasons are IPP keywords already; one without a -report/-warning/-error
    # suffix is an error (RFC 8011 section 5.4.12), as the device's conditions are.
    keywords = [r for r in printer["state_reasons"] if r != "none"]
    model = printer.get("model") or "printerd printer"

    add("printer-uri-supported", Tag.URI, uris)
    add("uri-security-supported", Tag.KEYWORD, ["none"] * len(uris))
    add("uri-authentication-supported", Tag.KEYWORD, ["requesting-user-name"] * len(uris))
    add("printer-name", Tag.NAME, name)
    add("printer-location", Tag.TEXT, "")
    add("printer-info", Tag.TEXT, f"printerd printer {name}")
    add("printer-more-info", Tag.URI, uri.replace("ipp://", "http://", 1))
    add("printer-make-and-model", Tag.TEXT, f"printerd {model}"[:127])
    add("printer-device-id", Tag.TEXT,
        f"MFG:printerd;MDL:{model};CMD:PWGRaster,JPEG,PNG,SVBRDF;CLS:PRINTER;")
    add("printer-state", Tag.ENUM, PRINTER_STATES.get(printer["state"], 3))
    add("printer-state-reasons", Tag.KEYWORD, keywords or ["none"])
    add("printer-state-message", Tag.TEXT, (printer.get("state_message") or "")[:255])
    add("printer-is-accepting-jobs", Tag.BOOLEAN, bool(printer.get("accepting", True)))
    add("queued-job-count", Tag.INTEGER, int(queued))
    add("printer-up-time", Tag.INTEGER, times.up())
    add("printer-current-time", Tag.DATE_TIME, times.date(now))
    add("printer-state-change-time", Tag.INTEGER, times.up(state_changed))
    add("printer-state-change-date-time", Tag.DATE_TIME, times.date(state_changed))
    add("printer-config-change-time", Tag.INTEGER, times.up(config_changed))
    add("printer-config-change-date-time", Tag.DATE_TIME, times.date(config_changed))
    add("printer-uuid", Tag.URI, printer_uuid(name, spool))
    add("printer-geo-location", Tag.UNKNOWN, [None])
    add("printer-organization", Tag.TEXT, "")
    add("printer-organizational-unit", Tag.TEXT, "")
    add("printer-icons", Tag.URI, uri.replace("ipp://", "http://", 1) + "/icon.png")
    add("printer-supply-info-uri", Tag.URI, uri.replace("ipp://", "http://", 1))
    add("printer-kind", Tag.KEYWORD, ["document", "photo"])

    add("ipp-versions-supported", Tag.KEYWORD, ["1.1", "2.0"])
    add("ipp-features-supported", Tag.KEYWORD, ["ipp-everywhere"])
    add("operations-supported", Tag.ENUM, sorted(OPERATIONS.values()))
    add("charset-configured", Tag.CHARSET, "utf-8")
    add("charset-supported", Tag.CHARSET, ["utf-8"])
    add("natural-language-configured", Tag.LANGUAGE, "en")
    add("generated-natural-language-supported", Tag.LANGUAGE, ["en"])
    add("document-format-default", Tag.MIME_TYPE, "application/octet-stream")
    add("document-format-supported", Tag.MIME_TYPE, list(DOCUMENT_FORMATS))
    add("compression-supported", Tag.KEYWORD, ["none", "deflate", "gzip"])
    add("pdl-override-supported", Tag.KEYWORD, "attempted")
    add("multiple-document-jobs-supported", Tag.BOOLEAN, False)
    add("multiple-operation-time-out", Tag.INTEGER, 300)
    add("multiple-operation-time-out-action", Tag.KEYWORD, "abort-job")
    add("job-ids-supported", Tag.BOOLEAN, True)
    add("preferred-attributes-supported", Tag.BOOLEAN, False)
    add("printer-get-attributes-supported", Tag.KEYWORD, ["document-format"])
    add("which-jobs-supported", Tag.KEYWORD, ["completed", "not-completed", "all"])
    add("job-creation-attributes-supported", Tag.KEYWORD, list(JOB_TEMPLATE + JOB_DESCRIPTION))
    add("job-account-id-supported", Tag.BOOLEAN, False)
    add("job-accounting-user-id-supported", Tag.BOOLEAN, False)
    add("overrides-supported", Tag.KEYWORD, ["document-number", "pages"])
    add("identify-actions-default", Tag.KEYWORD, ["sound"])
    add("identify-actions-supported", Tag.KEYWORD, ["sound", "display"])
    add("job-priority-default", Tag.INTEGER, 50)
    add("job-priority-supported", Tag.INTEGER, 1)
    add("job-hold-until-default", Tag.KEYWORD, "no-hold")
    add("job-hold-until-supported", Tag.KEYWORD, ["no-hold", "indefinite"])
    add("job-sheets-default", Tag.KEYWORD, "none")
    add("job-sheets-supported", Tag.KEYWORD, ["none"])

    add("color-supported", Tag.BOOLEAN, True)
    add("pages-per-minute", Tag.INTEGER, 1)
    add("pages-per-minute-color", Tag.INTEGER, 1)
    add("copies-default", Tag.INTEGER, 1)
    add("copies-supported", Tag.RANGE, [(1, 1)])
    add("finishings-default", Tag.ENUM, [3])
    add("finishings-supported", Tag.ENUM, [3])
    add("orientation-requested-default", Tag.ENUM, 3)
    add("orientation-requested-supported", Tag.ENUM, [3, 4, 5, 6])
    add("output-bin-default", Tag.KEYWORD, "face-up")
    add("output-bin-supported", Tag.KEYWORD, ["face-up"])
    add("print-quality-default", Tag.ENUM, 4)
    add("print-quality-supported", Tag.ENUM, [3, 4, 5])
    add("printer-resolution-default", Tag.RESOLUTION, (dpi, dpi, 3))
    add("printer-resolution-supported", Tag.RESOLUTION, [(dpi, dpi, 3)])
    add("sides-default", Tag.KEYWORD, "one-sided")
    add("sides-supported", Tag.KEYWORD, ["one-sided"])
    add("print-color-mode-default", Tag.KEYWORD, "color")
    add("print-color-mode-supported", Tag.KEYWORD, ["auto", "color", "monochrome"])
    add("print-content-optimize-default", Tag.KEYWORD, "auto")
    add("print-content-optimize-supported", Tag.KEYWORD, ["auto", "photo", "graphic"])
    add("print-rendering-intent-default", Tag.KEYWORD, "auto")
    add("print-rendering-intent-supported", Tag.KEYWORD, ["auto", "perceptual"])
    add("printerd-finish-default", Tag.KEYWORD, "matte")
    add("printerd-finish-supported", Tag.KEYWORD, list(FINISHES))
    add("landscape-orientation-requested-preferred", Tag.ENUM, 5)

    media_ready = [MEDIA_DEFAULT] if printer.get("media", {}).get("ready", True) else []
    add("media-default", Tag.KEYWORD, MEDIA_DEFAULT)
    add("media-supported", Tag.KEYWORD, list(MEDIA))
    if media_ready:
        add("media-ready", Tag.KEYWORD, media_ready)
        add("media-col-ready", Tag.BEG_COLLECTION, [_media_col(k) for k in media_ready])
    else:  # out of paper: nothing is ready
        add("media-ready", Tag.NO_VALUE, [None])
        add("media-col-ready", Tag.NO_VALUE, [None])
    add("media-col-default", Tag.BEG_COLLECTION, [_media_col(MEDIA_DEFAULT)])
    add("media-col-database", Tag.BEG_COLLECTION, [_media_col(k, t) for k in MEDIA for t in ("main",)])
    add("media-col-supported", Tag.KEYWORD, ["media-key", "media-size", "media-bottom-margin", "media-left-margin",
                                              "media-right-margin", "media-top-margin", "media-source", "media-type"])
    add("media-size-supported", Tag.BEG_COLLECTION,
        [collection([("x-dimension", Tag.INTEGER, w), ("y-dimension", Tag.INTEGER, h)]) for w, h in MEDIA.values()])
    for side in ("bottom", "left", "right", "top"):
        add(f"media-{side}-margin-supported", Tag.INTEGER, [_MARGIN])
    add("media-key-supported", Tag.KEYWORD, list(MEDIA))
    add("media-source-supported", Tag.KEYWORD, ["main"])
    add("media-type-supported", Tag.KEYWORD, list(MEDIA_TYPES))

    add("pwg-raster-document-resolution-supported", Tag.RESOLUTION, [(r, r, 3) for r in PWG_RASTER_RESOLUTIONS])
    add("pwg-raster-document-sheet-back", Tag.KEYWORD, "normal")
    add("pwg-raster-document-type-supported", Tag.KEYWORD, list(PWG_RASTER_TYPES))
    add("urf-supported", Tag.KEYWORD, ["V1.4", "CP1", "W8", "SRGB24", "RS" + "-".join(map(str, PWG_RASTER_RESOLUTIONS))])

    inks = printer.get("inks") or []
    if inks:
        add("marker-names", Tag.NAME, [i["name"] for i in inks])
        add("marker-colors", Tag.NAME, [i.get("color") or "none" for i in inks])
        add("marker-types", Tag.KEYWORD, [i.get("type") or "ribbon" for i in inks])
        add("marker-levels", Tag.INTEGER, [i["level"] if i["level"] is not None else -2 for i in inks])
        add("marker-low-levels", Tag.INTEGER, [5] * len(inks))
        add("marker-high-levels", Tag.INTEGER, [100] * len(inks))
        add("printer-supply", Tag.OCTET_STRING, [_supply(i, n + 1) for n, i in enumerate(inks)])
        add("printer-supply-description", Tag.TEXT, [f"{i['name']} ribbon" for i in inks])
    else:  # the device has not said yet (not connected): the counts must still agree
        add("printer-supply", Tag.OCTET_STRING, [b"index=1;class=supplyThatIsConsumed;type=ribbon;"
                                                 b"unit=percent;maxcapacity=100;level=-2;"])
        add("printer-supply-description", Tag.TEXT, ["ribbon"])
    return g


def job_attributes(job: dict[str, Any], *, printer_uri: str, spool: str, started: float, now: float,
                   document_format: str | None = None) -> Group:
    """The job description and status attributes of ``job`` (an engine Job dict)."""
    g = Group(Tag.JOB)
    add = g.add
    times = _Times(started, now)
    job_id = int(job["id"])
    add("job-id", Tag.INTEGER, job_id)
    add("job-uri", Tag.URI, f"{printer_uri}/{job_id}")
    add("job-uuid", Tag.URI, job_uuid(job["printer"], spool, job_id))
    add("job-printer-uri", Tag.URI, printer_uri)
    add("job-name", Tag.NAME, job.get("title") or f"job {job_id}")
    add("job-originating-user-name", Tag.NAME, job.get("requesting_user") or job.get("owner") or "anonymous")
    add("job-state", Tag.ENUM, JOB_STATES.get(job["state"], 3))
    add("job-state-reasons", Tag.KEYWORD, list(job.get("state_reasons") or ["none"]))
    add("job-state-message", Tag.TEXT, (job.get("message") or job.get("stage_detail") or "")[:255])
    add("job-printer-up-time", Tag.INTEGER, times.up())
    add("time-at-creation", Tag.INTEGER, times.up(job["created"]))
    add("date-time-at-creation", Tag.DATE_TIME, times.date(job["created"]))
    for what in ("processing", "completed"):
        t = job.get("started" if what == "processing" else "completed")
        if t:
            add(f"time-at-{what}", Tag.INTEGER, times.up(t))
            add(f"date-time-at-{what}", Tag.DATE_TIME, times.date(t))
        else:
            add(f"time-at-{what}", Tag.NO_VALUE, [None])
            add(f"date-time-at-{what}", Tag.NO_VALUE, [None])
    add("job-k-octets", Tag.INTEGER, (int(job.get("size") or 0) + 1023) // 1024)
    done = 1 if job["state"] == "completed" else 0
    add("job-impressions", Tag.INTEGER, 1)
    add("job-impressions-completed", Tag.INTEGER, done)
    add("job-media-sheets-completed", Tag.INTEGER, done)
    add("number-of-documents", Tag.INTEGER, 0 if "job-incoming" in (job.get("state_reasons") or []) else 1)
    add("number-of-intervening-jobs", Tag.INTEGER, 0)
    add("job-priority", Tag.INTEGER, 50)
    add("job-hold-until", Tag.KEYWORD, "indefinite" if job["state"] == "pending-held"
        and "job-incoming" not in job["state_reasons"] else "no-hold")
    add("job-printerd-progress", Tag.INTEGER, int(round(100 * float(job.get("progress") or 0.0))))
    if document_format:
        add("document-format", Tag.MIME_TYPE, document_format)
    return g
