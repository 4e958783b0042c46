"""Command line: ``python -m devices send|status|abort|list`` (see :mod:`devices.cli`)."""
# The first statement is the guard: a Ctrl-C while the command loads (numpy, pyserial) is
# exit 130 and one line from here on. Before it, the interpreter itself is starting (runpy,
# site) and no code of the project can catch the signal. Once devices.interrupts is
# installed, a Ctrl-C is only recorded (never raised inside an import) and acted on at the
# command's first wait.
try:
    import sys

    from devices import interrupts

    interrupts.install()
    from devices.cli import main
except KeyboardInterrupt:
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("python -m devices: interrupted; nothing was sent", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    sys.exit(main())
