"""devices: the printer protocol, its transports (pyserial, pyusb) and the driver.

Knows separations and the protocol, not reflectance.
"""
