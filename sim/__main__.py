"""Command line: ``python -m sim serve --pty ...`` (see :mod:`sim.cli`)."""
# The first statement is the guard: a Ctrl-C while the command loads (numpy, the protocol)
# is exit 130 and one line from here on. Before it, the interpreter itself is starting
# (runpy, site) and no code of the project can catch the signal.
try:
    import sys

    from devices import interrupts  # Ctrl-C recorded from here on, acted on at known points

    interrupts.install()
    from sim.cli import main
except KeyboardInterrupt:
    import sys

    print("python -m sim: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    sys.exit(main())
