"""printerd: the daemon, its API, the job journal, the operator CLI and the CUPS backend.

It orchestrates the one-way flow document -> theta_h curves -> ink weights -> dot indices
-> separations -> frames on the wire, built from :mod:`gamut`, :mod:`halftone`,
:mod:`devices` and :mod:`sim`.
"""

__version__ = "0.1.0"
