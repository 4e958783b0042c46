"""halftone: dots/s of vector error diffusion (57 composites), a streamed letter page at 600 dpi (time, peak memory), HVS error of Ostromoukhov and Zhou-Fang vs Floyd-Steinberg."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import median_time

N_COMPOSITES = 57


class SmoothField:
    """A lazy (H, W, N) field of convex weights: softmax of three low-frequency plane waves per
    composite, so weights vary smoothly like a gamut-mapped photograph. Row slices are computed
    on demand (a page never exists as one array); ``seconds`` accumulates the time spent."""

    def __init__(self, height: int, width: int, n: int = N_COMPOSITES, seed: int = 0,
                 sharpness: float = 4.0) -> None:
        self.shape = (height, width, n)
        rng = np.random.default_rng(seed)
        self._fy = rng.uniform(0.5, 3.0, size=(3, n))
        fx = rng.uniform(0.5, 3.0, size=(3, n))
        phase = rng.uniform(0, 2 * np.pi, size=(3, n))
        bias = rng.normal(0, 0.5, size=n)
        self._sharpness = sharpness
        # sin(a y + b x + p) = sin(a y) cos(b x + p) + cos(a y) sin(b x + p): column factors
        # once, so a row costs O(W N) multiply-adds instead of O(W N) sines.
        angle = 2 * np.pi * fx * (np.arange(width) / width)[:, None, None] + phase
        self._cos_x = np.cos(angle)
        self._sin_x = np.sin(angle)
        self._bias = bias
        self.seconds = 0.0

    def __getitem__(self, rows: slice) -> np.ndarray:
        t = time.perf_counter()
        h, w, n = self.shape
        y0, y1, _ = rows.indices(h)
        a = 2 * np.pi * self._fy * (np.arange(y0, y1) / h)[:, None, None]  # (rows, 3, n)
        waves = (np.sin(a)[:, None] * self._cos_x + np.cos(a)[:, None] * self._sin_x).sum(axis=2)
        logits = self._sharpness * (waves / 3 + self._bias)
        logits -= logits.max(axis=-1, keepdims=True)
        e = np.exp(logits)
        out = e / e.sum(axis=-1, keepdims=True)
        self.seconds += time.perf_counter() - t
        return out


def _row(benchmark: str, method: str, size: str, value: float, unit: str, detail: str = "") -> dict:
    return {"benchmark": benchmark, "method": method, "size": size, "value": value, "unit": unit,
            "detail": detail}


def _median_cpu_time(fn, repeats: int) -> float:
    """Median process CPU time of ``fn``: less inflated than wall time when other jobs
    compete for the cores (still inflated by a busy sibling hyperthread)."""
    times = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        times.append(time.process_time() - t)
    return float(np.median(times))


def _throughput(quick: bool) -> list[dict]:
    from halftone import Diffuser

    h, w = (64, 256) if quick else (256, 2048)
    field = SmoothField(h, w)
    page = np.concatenate([field[y:y + 16] for y in range(0, h, 16)])
    rows = []
    for method in ("floyd-steinberg", "ostromoukhov", "zhou-fang"):
        for dtype in (np.float32, np.float64):
            weights = page.astype(dtype)

            def run() -> None:
                Diffuser(N_COMPOSITES, w, method).process(weights)

            t = median_time(run, repeats=3 if quick else 5)
            cpu = _median_cpu_time(run, repeats=3 if quick else 5)
            for seconds, clock in ((t, "wall"), (cpu, "CPU")):
                rows.append(_row("dots per second", method, f"{h}x{w}x{N_COMPOSITES}",
                                 h * w / seconds, f"dots/s ({clock})",
                                 f"{np.dtype(dtype).name} weights, incl. weight check; 1 thread"))
    # Both cores: two swaths diffused concurrently (one seam row of fresh error).
    from halftone import diffuse
    weights = page.astype(np.float32)
    for method in ("floyd-steinberg", "ostromoukhov"):
        t = median_time(lambda: diffuse(weights, method, swaths=2), repeats=3 if quick else 5)
        rows.append(_row("dots per second", method, f"{h}x{w}x{N_COMPOSITES}", h * w / t,
                         "dots/s (wall)", "float32 weights, incl. weight check; 2 swaths, 2 threads"))
    return rows


def _letter_page_child(height: int, width: int, band_rows: int, write: bool,
                       prefetch: int) -> None:
    """Run in a subprocess: the whole pipeline on a page, band by band; print JSON.

    prefetch 0 runs the stages one after the other and times each; prefetch >= 1 runs
    ``halftone.stream_halftone``, which prepares the next band (document rows, resampling,
    ink limits) in a worker thread while the current one is diffused and separated.
    """
    from gamut.inks import load_inkset

    import halftone

    inkset = load_inkset("alps-reference")
    doc = SmoothField(height // 4, width // 4, len(inkset.names))  # 150 ppi -> 600 dpi
    limits = {"white": 0.8, "silver": 0.9}
    planes = {ink: np.zeros((height, width), dtype=bool) for ink in inkset.physical}
    times: dict[str, float] = {}
    start = time.perf_counter()
    bands = halftone.resample_bands(doc, (height, width), band_rows=band_rows, dtype=np.float32)
    y = 0
    if prefetch:
        for band in halftone.stream_halftone(bands, inkset, limits=limits, prefetch=prefetch):
            for ink, plane in band.planes.items():
                planes[ink][band.row:band.row + plane.shape[0]] = plane
            y = band.row + band.indices.shape[0]
        times["pipelined"] = time.perf_counter() - start
    else:
        limiter = halftone.InkLimiter(inkset, limits)
        diffuser = halftone.Diffuser(len(inkset.names), width, "ostromoukhov")
        times.update(dict.fromkeys(("resample", "limits", "diffuse", "separate"), 0.0))
        t = time.perf_counter()
        for band in bands:
            t1 = time.perf_counter()
            times["resample"] += t1 - t
            limited = limiter(band, row_offset=y)
            t2 = time.perf_counter()
            indices = diffuser.process(limited)
            t3 = time.perf_counter()
            for ink, plane in halftone.separations(indices, inkset).items():
                planes[ink][y:y + band.shape[0]] = plane
            y += band.shape[0]
            t = time.perf_counter()
            times["limits"] += t2 - t1
            times["diffuse"] += t3 - t2
            times["separate"] += t - t3
        times["resample"] -= doc.seconds  # report the synthetic document on its own
        times["document"] = doc.seconds
    if write:
        with tempfile.TemporaryDirectory() as folder:
            t = time.perf_counter()
            halftone.write_separations(planes, folder, inkset, dpi=(600, 600))
            times["write"] = time.perf_counter() - t
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"times": times, "maxrss_mib": _peak_rss_mib(), "rows": y,
                      "cpu_s": cpu.ru_utime + cpu.ru_stime}))


def _peak_rss_mib() -> float:
    """Peak resident memory of this process in MiB.

    Linux keeps ``ru_maxrss`` across fork and exec, so a child started by a big parent would
    report the parent's peak; ``VmHWM`` belongs to the process's own address space.
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _letter_page(quick: bool) -> list[dict]:
    height, width = (824, 640) if quick else (6600, 5100)
    band_rows = 32
    size = f"{width}x{height} ({band_rows}-row bands)"
    rows = []
    for prefetch in (0, 1):
        code = ("from benchmarks.halftone import _letter_page_child; "
                f"_letter_page_child({height}, {width}, {band_rows}, {not quick and not prefetch}, "
                f"{prefetch})")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              check=True)
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        times = result["times"]
        mode = "pipelined (prefetch 1)" if prefetch else "sequential"
        rows.append(_row("letter page 600 dpi", mode, size, result["maxrss_mib"], "MiB peak RSS",
                         "subprocess VmHWM: interpreter, libraries, 8 bool planes, bands"))
        rows.append(_row("letter page 600 dpi", mode, size, sum(times.values()), "s wall",
                         "150 ppi synthetic doc -> bilinear -> limits -> ostromoukhov -> "
                         "separate" + (" -> write" if "write" in times else "")))
        rows.append(_row("letter page 600 dpi", mode, size, result["cpu_s"], "s CPU",
                         "user + system of the subprocess"))
        if not prefetch:
            for stage, seconds in times.items():
                rows.append(_row("letter page 600 dpi", mode, size, seconds, f"s {stage}"))
            rows.append(_row("letter page 600 dpi", mode, size, height * width / times["diffuse"],
                             "dots/s diffuse", "incl. weight check"))
    return rows


def _test_images(quick: bool) -> dict[str, np.ndarray]:
    h, w = (96, 192) if quick else (256, 512)
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, w)[None, :].repeat(h, 0)
    images = {"ramp 2 composites": np.stack([t, 1 - t], axis=-1)}
    # A ramp through 8 composites: piecewise-linear barycentric path.
    s = t * 7
    lo = np.floor(np.minimum(s, 6.999)).astype(int)
    f = s - lo
    ramp8 = np.zeros((h, w, 8))
    np.put_along_axis(ramp8, lo[..., None], (1 - f)[..., None], axis=-1)
    np.put_along_axis(ramp8, (lo + 1)[..., None], f[..., None], axis=-1)
    images["ramp 8 composites"] = ramp8
    for name, vec in (("constant 0.05/0.95", np.array([0.05, 0.95])),
                      ("constant 0.5/0.5", np.array([0.5, 0.5])),
                      ("constant 1/3 x 3", np.full(3, 1 / 3)),
                      ("constant random 8", rng.dirichlet(np.ones(8))),
                      ("constant random 57", rng.dirichlet(np.ones(57)))):
        images[name] = np.broadcast_to(vec, (h, h, vec.size)).copy()
    field = SmoothField(h, w, seed=5)
    images["smooth field 57"] = np.concatenate([field[y:y + 16] for y in range(0, h, 16)])
    return images


def _hvs(quick: bool) -> list[dict]:
    from halftone import diffuse, hvs_error

    rows = []
    for name, weights in _test_images(quick).items():
        errors = {m: hvs_error(diffuse(weights, m), weights, dpi=600, viewing_distance=12)
                  for m in ("floyd-steinberg", "ostromoukhov", "zhou-fang")}
        size = "x".join(map(str, weights.shape))
        for method, e in errors.items():
            rows.append(_row(f"HVS error: {name}", method, size, e, "rms",
                             "Nasanen CSF, 600 dpi, 12 in"))
        for method, short in (("ostromoukhov", "ost"), ("zhou-fang", "zf")):
            rows.append(_row(f"HVS error: {name}", f"ratio {short}/fs", size,
                             errors[method] / errors["floyd-steinberg"], "ratio",
                             "< 1: less visible than Floyd-Steinberg"))
    return rows


def run(quick: bool = False) -> list[dict]:
    """Rows: diffusion throughput, the streamed letter page, HVS errors of the test images."""
    # The page runs first, in subprocesses, while this process is still small.
    page = _letter_page(quick)
    return _throughput(quick) + page + _hvs(quick)
