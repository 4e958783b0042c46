"""Helpers of the IPP tests: a daemon with the IPP front, raw IPP requests, and the folder
``ipptool`` runs Debian's test files in, with the sample documents those files name.

Debian's cups-ipp-utils ships the test files but not the documents their print tests send
(the PWG raster sample set, the PDF and PostScript pages, the JPEGs). :func:`ipptool_folder`
copies the test files into a folder and makes every document there: the JPEGs with
OpenImageIO, the PDF/PostScript pages and every PWG raster sample with Ghostscript
(``-sDEVICE=pwgraster``), one per resolution and raster type the printer advertises, in the
``pwg-raster-samples-RESdpi/TYPE/NAME-TYPE-RESdpi.pwg`` layout ``ipp-everywhere.test`` names.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
from pathlib import Path

import numpy as np

from printerd.fronts.ipp.attributes import PWG_RASTER_RESOLUTIONS, PWG_RASTER_TYPES
from printerd.fronts.ipp.encoding import Message, Tag, decode, encode

TESTS = Path("/usr/share/cups/ipptool")
HAVE_IPPTOOL = shutil.which("ipptool") is not None and (TESTS / "ipp-everywhere.test").is_file()
HAVE_GS = shutil.which("gs") is not None

#: PostScript page sizes in points.
_SIZES = {"a4": (595, 842), "letter": (612, 792), "4x6": (288, 432)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_jpeg(path: Path, width: int = 48, height: int = 32, grey: bool = False, seed: int = 0) -> Path:
    import OpenImageIO as oiio

    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width]
    rgb = np.stack([x / width, y / height, 0.5 + 0.5 * np.sin(x / 5.0)], axis=-1)
    rgb = np.clip(rgb + 0.05 * rng.standard_normal(rgb.shape), 0, 1)
    pixels = (rgb.mean(axis=-1, keepdims=True) if grey else rgb) * 255
    buf = oiio.ImageBuf(np.ascontiguousarray(pixels.astype(np.uint8)))
    if not buf.write(str(path)):
        raise RuntimeError(buf.geterror())
    return path


def _page_ps(size: str, pages: int, colour: bool) -> str:
    w, h = _SIZES[size]
    out = [f"%!PS-Adobe-3.0\n%%BoundingBox: 0 0 {w} {h}\n<< /PageSize [{w} {h}] >> setpagedevice\n"]
    for n in range(pages):
        out.append("/Helvetica findfont 24 scalefont setfont\n")
        out.append(f"{w * 0.1:.0f} {h * 0.8:.0f} moveto (printerd page {n + 1}) show\n")
        if colour:
            out.append(f"1 0 0 setrgbcolor {w * 0.1:.0f} {h * 0.4:.0f} {w * 0.3:.0f} {h * 0.2:.0f} rectfill\n")
            out.append(f"0 0 1 setrgbcolor {w * 0.5:.0f} {h * 0.4:.0f} {w * 0.3:.0f} {h * 0.2:.0f} rectfill\n")
        else:
            out.append(f"0.4 setgray {w * 0.1:.0f} {h * 0.4:.0f} {w * 0.7:.0f} {h * 0.2:.0f} rectfill\n")
        out.append("showpage\n")
    return "".join(out)


def _gs(args: list[str], cwd: Path) -> None:
    subprocess.run(["gs", "-q", "-dSAFER", "-dBATCH", "-dNOPAUSE", *args], cwd=cwd, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120)


def pwg_raster(ps: Path, out: Path, dpi: int, raster_type: str) -> Path:
    """``ps`` rendered to PWG raster ``out`` at ``dpi`` as ``sgray_8`` or ``srgb_8``."""
    colours = {"sgray_8": ["-dcupsColorSpace=18", "-dcupsBitsPerColor=8"],
               "srgb_8": ["-dcupsColorSpace=19", "-dcupsBitsPerColor=8"]}[raster_type]
    out.parent.mkdir(parents=True, exist_ok=True)
    _gs(["-sDEVICE=pwgraster", f"-r{dpi}", *colours, f"-sOutputFile={out}", str(ps)], ps.parent)
    return out


def ipptool_folder(folder: Path) -> Path:
    """``folder`` with Debian's ipptool test files and every sample document they print."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("ipp-everywhere.test", "ipp-2.0.test", "ipp-1.1.test"):
        shutil.copy(TESTS / name, folder / name)
    write_jpeg(folder / "color.jpg")
    write_jpeg(folder / "gray.jpg", grey=True, seed=1)
    sources = {"color.jpg-4x6": ("4x6", 1, True), "gray.jpg-4x6": ("4x6", 1, False),
               "document-a4": ("a4", 2, True), "document-letter": ("letter", 2, True),
               "onepage-a4": ("a4", 1, True), "onepage-letter": ("letter", 1, True)}
    for stem, (size, pages, colour) in sources.items():
        (folder / f"{stem}.ps").write_text(_page_ps(size, pages, colour))
    for size in ("a4", "letter"):  # the PDF and PostScript pages ipp-1.1.test names
        _gs(["-sDEVICE=pdfwrite", f"-sOutputFile=document-{size}.pdf", f"document-{size}.ps"], folder)
    for dpi in PWG_RASTER_RESOLUTIONS:
        for raster_type in PWG_RASTER_TYPES:
            kind = raster_type.replace("_", "-")
            for stem in sources:
                if stem.startswith("gray") and raster_type != "sgray_8":
                    continue  # the test file prints gray.jpg only as grey raster
                pwg_raster(folder / f"{stem}.ps",
                           folder / f"pwg-raster-samples-{dpi}dpi" / kind / f"{stem}-{kind}-{dpi}dpi.pwg",
                           dpi, raster_type)
    # ipptool opens every FILE of a test file when it reads it, even in tests it then skips
    # (SKIP-IF-NOT-DEFINED HAVE_720DPI, ...): the samples of resolutions and types the printer
    # does not advertise are empty files, never sent.
    for line in (folder / "ipp-everywhere.test").read_text().splitlines():
        words = line.split()
        if len(words) == 2 and words[0] == "FILE" and words[1].endswith(".pwg"):
            path = folder / words[1]
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                path.touch()
    return folder


def request(op: int, uri: str, *, request_id: int = 1, user: str = "alice", data: bytes = b"",
            operation: list[tuple[str, int, object]] = (), job: list[tuple[str, int, object]] = ()) -> Message:
    msg = Message((2, 0), op, request_id)
    g = msg.new_group(Tag.OPERATION)
    g.add("attributes-charset", Tag.CHARSET, "utf-8")
    g.add("attributes-natural-language", Tag.LANGUAGE, "en")
    g.add("printer-uri", Tag.URI, uri)
    g.add("requesting-user-name", Tag.NAME, user)
    for name, tag, value in operation:
        g.add(name, tag, value)
    if job:
        jg = msg.new_group(Tag.JOB)
        for name, tag, value in job:
            jg.add(name, tag, value)
    msg.data = data
    return msg


def post(port: int, body: bytes, path: str = "/ipp/print/p", timeout: float = 60.0) -> tuple[int, bytes, bool]:
    """POST ``body`` over a raw socket: (HTTP status, body, whether the server closed)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/ipp\r\n"
                  f"Content-Length: {len(body)}\r\n\r\n".encode() + body)
        raw = b""
        while b"\r\n\r\n" not in raw:
            chunk = s.recv(65536)
            if not chunk:
                raise ConnectionError(f"closed before answering: {raw!r}")
            raw += chunk
        head, rest = raw.split(b"\r\n\r\n", 1)
        status = int(head.split()[1])
        headers = {k.strip().lower(): v.strip() for k, v in
                   (line.split(b":", 1) for line in head.split(b"\r\n")[1:] if b":" in line)}
        length = int(headers.get(b"content-length", b"0"))
        while len(rest) < length:
            chunk = s.recv(65536)
            if not chunk:
                break
            rest += chunk
        closed = headers.get(b"connection", b"").lower() == b"close"
        return status, rest, closed


def call(port: int, msg: Message, path: str = "/ipp/print/p") -> Message:
    status, body, _ = post(port, encode(msg), path)
    assert status == 200, (status, body[:200])
    return decode(body)


def attrs(msg: Message, tag: int = Tag.JOB) -> dict[str, list]:
    g = msg.group(tag)
    return {a.name: a.values for a in g} if g is not None else {}

