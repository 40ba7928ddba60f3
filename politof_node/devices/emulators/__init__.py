"""Emulators of the devices and the simulated world they share.

``stage_emulator``: a K10CR1 speaking APT bytes on a pseudo-terminal (opened by the real
driver through pyserial); ``usb_emulator``: the MLX75027 USB bridge as a pyusb backend
(opened by the real driver through pyusb); ``simworld``: the scene both look at, so that
turning the emulated stage changes what the emulated sensor sees; ``backends``: the
``sim://`` openers that start an emulator and the real driver on it."""
