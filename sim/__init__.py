"""sim: a simulated printer that speaks the printerd protocol over a pty or a pyusb backend.

Modules: ``printer`` (device model and job state machine behind a device-role Link),
``pty_server`` (pseudo-terminal serving, line pacing, cable pulls), ``usb_backend`` (a pyusb
backend presenting a USB printer-class device), ``faults`` (what can go wrong), ``render``
(PNG preview of what was printed), ``testing`` (run ``python -m sim serve`` in a child
process). See ``docs/simulator.md``.
"""
