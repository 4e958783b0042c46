"""sim: a simulated printer that speaks the printerd protocol over a pty or a pyusb backend."""
