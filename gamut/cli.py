"""What every command line of the project shares: one error boundary and argument checks.

Outputs are written with :mod:`common.atomic` (under a temporary name, renamed into place
when complete, never over a device or a folder that is not the writer's); its
:class:`~common.atomic.OutputError` is exit 1 here. :func:`run_command` is the boundary every
``python -m ...`` entry point of gamut, halftone and benchmarks runs its body in:

- 0: done;
- 1: the environment failed (an unwritable output, a full disk): one line naming the path;
- 2: bad input (a file, a field, an option): one line naming it;
- 130: interrupted (Ctrl-C, at any moment): one line.

This module sits in gamut, the lowest package, so halftone and benchmarks can use it;
devices and sim keep their own (they must not import gamut).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from common.atomic import OutputError

__all__ = ["ArgumentParser", "EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED", "BadInput",
           "OutputError", "check_memory", "finite_positive", "memory_available", "positive_int", "install_startup_guard", "interrupt_after", "check_distinct_output", "run_command", "one_line"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class BadInput(ValueError):
    """A file, a field or an option the command refuses (exit 2)."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line (and exit 2, as argparse's)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {one_line(message)} (see --help)\n")


def one_line(text: object) -> str:
    """``text`` on one line (an exception's message may hold newlines)."""
    return " ".join(str(text).split()) or "(no message)"


def memory_available() -> int:
    """Bytes of memory the kernel says a new allocation can get (``MemAvailable``)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


def check_memory(need: float, what: str) -> None:
    """Refuse, before allocating, work that needs more memory than is available.

    Raises ``MemoryError(message)`` (bad input, exit 2 at :func:`run_command`) naming
    ``what`` (the option that asked for it) and both numbers.
    """
    have = memory_available()
    if need > have:
        raise MemoryError(f"{what}: needs about {_gib(need)} of memory, {_gib(have)} available")


def finite_positive(text: str) -> float:
    """``argparse`` type: a finite number > 0 (``nan``, ``inf``, 0 and negatives refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite and > 0")
    return value


def positive_int(text: str) -> int:
    """``argparse`` type: an integer > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be > 0")
    return value


def check_distinct_output(inputs: list[str | os.PathLike], out: str | os.PathLike) -> None:
    """Refuse an output that is one of the inputs (it would overwrite what it reads)."""
    out = Path(out)
    for src in inputs:
        src = Path(src)
        try:
            same = out.exists() and os.path.samefile(src, out)
        except OSError:
            same = False
        if same or out.resolve() == src.resolve():
            raise BadInput(f"{out}: the output is the input {src}; choose another output file")


@contextlib.contextmanager
def interrupt_after() -> Iterator[None]:
    """Defer a Ctrl-C inside a native solver call to ``KeyboardInterrupt`` once it returns.

    CasADi catches a ``KeyboardInterrupt`` raised in its callbacks, prints a warning and
    returns the IPOPT status ``NonIpopt_Exception_Thrown``, and the caller carries on: a
    Ctrl-C was lost. Inside this block SIGINT only sets a flag (the solve, a bounded number
    of iterations, finishes undisturbed and prints nothing); leaving the block raises
    ``KeyboardInterrupt`` if one came. Outside the main thread, or when SIGINT is not
    Python's default handler (a daemon's own), it does nothing.
    """
    import threading

    previous = signal.getsignal(signal.SIGINT)
    if (threading.current_thread() is not threading.main_thread()
            or previous not in (signal.default_int_handler, _guard_sigint)):
        yield
        return
    came: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: came.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if came:
        raise KeyboardInterrupt


def _restore_sigint() -> None:
    # A native library may leave its own SIGINT handler in place; the Python one must be
    # back so the next Ctrl-C is KeyboardInterrupt.
    if signal.getsignal(signal.SIGINT) not in (signal.default_int_handler, _guard_sigint):
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGINT, signal.default_int_handler)


def install_startup_guard() -> None:
    """Make a Ctrl-C while a ``python -m`` command is still importing exit 130 with one line.

    Installed by ``gamut/__init__`` while ``runpy`` loads a ``-m`` module (``sys.argv[0]`` is
    still ``"-m"``), before the module's imports (numpy, numba, CasADi) run; once ``main``
    runs, :func:`run_command` handles the interrupt. Other exceptions go to the previous hook.
    """
    previous = sys.excepthook

    def hook(kind, value, tb):
        if issubclass(kind, KeyboardInterrupt) or _SIGINT_SEEN:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            print(f"python -m {_module_name() or 'command'}: interrupted while starting; nothing was written",
                  file=sys.stderr, flush=True)
            os._exit(EXIT_INTERRUPTED)
        previous(kind, value, tb)

    sys.excepthook = hook
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _guard_sigint)


#: Set by the start-up guard's SIGINT handler.
_SIGINT_SEEN: list[int] = []


def _guard_sigint(signum, frame):
    # Python's own behaviour, remembered: a Ctrl-C inside a C extension's import comes out
    # as that extension's ImportError (numpy's "PyCapsule_Import could not import").
    _SIGINT_SEEN.append(signum)
    raise KeyboardInterrupt


def _module_name() -> str:
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    name = getattr(spec, "name", "") or ""
    return name[:-len(".__main__")] if name.endswith(".__main__") else name


def run_command(prog: str, body: Callable[[], int | None], *,
                bad_input: tuple[type[BaseException], ...] = ()) -> int:
    """Run ``body`` inside the error boundary; returns the exit status (see the module).

    Parameters
    ----------
    prog : str
        The command's name, e.g. ``"python -m halftone"``, first word of every message.
    body : callable
        The command; returns its exit status (``None`` is 0).
    bad_input : tuple of exception types
        Exceptions that mean bad input besides ``ValueError``, ``KeyError``, ``TypeError``,
        ``OverflowError``, ``RecursionError``, ``FileNotFoundError``, ``IsADirectoryError``,
        ``NotADirectoryError`` (for inputs) and ``MemoryError`` (a size refused).
    """
    try:
        try:
            status = body()
        except Exception:
            # A Ctrl-C that a library turned into its own error: numpy's ImportError inside
            # its C-extension import, CasADi's RuntimeError while it builds derivatives
            # through a Python callback. The start-up guard's handler saw the signal.
            if _SIGINT_SEEN:
                raise KeyboardInterrupt from None
            raise
        finally:
            _restore_sigint()
        return EXIT_OK if status is None else int(status)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not interrupt the message
        print(f"{prog}: interrupted; no output was replaced", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OutputError as exc:
        print(f"{prog}: {exc.filename}: {one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    except (PermissionError, IsADirectoryError, NotADirectoryError, FileNotFoundError) as exc:
        # A missing file or folder is bad input (2); one that cannot be written is the
        # environment (1). Both name the path.
        where = exc.filename if exc.filename is not None else ""
        print(f"{prog}: {where}: {one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT if isinstance(exc, FileNotFoundError) else EXIT_FAILED
    except OSError as exc:
        if exc.errno is None:  # raised by a reader with a message, e.g. an unreadable file
            print(f"{prog}: {one_line(exc)}", file=sys.stderr)
            return EXIT_BAD_INPUT
        where = exc.filename if exc.filename is not None else "output"
        print(f"{prog}: {where}: {one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_FAILED
    except RecursionError:
        print(f"{prog}: input nested too deeply", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MemoryError as exc:
        print(f"{prog}: {one_line(exc) if exc.args else 'out of memory'}", file=sys.stderr)
        return EXIT_BAD_INPUT if exc.args else EXIT_FAILED
    except (ValueError, KeyError, TypeError, OverflowError, *bad_input) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"{prog}: {one_line(message)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # noqa: BLE001  (the boundary: a bug is one line, not a traceback)
        print(f"{prog}: internal error: {type(exc).__name__}: {one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED

