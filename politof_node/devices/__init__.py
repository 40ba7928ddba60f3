"""Device layer: K10CR1 rotation stage over APT (pyserial) and the MLX75027 sensor behind
its USB bridge (pyusb), each with an emulator that the same driver code talks to through
the real transport.

Devices are opened by URL (``registry.open_stage`` / ``open_sensor``: ``serial://``,
``usb://``, ``sim://``).  Modules: ``apt`` (APT codec), ``stage`` (K10CR1 driver),
``mlx75027`` (register map and settings), ``usb_protocol`` (bridge codec), ``mlx_driver``
(MLX75027 camera driver), ``emulators/`` (both emulators and the simulated world they share),
``urls`` (URL parsing), ``registry`` (scheme -> opener), ``errors`` (the exception tree),
``sequencer`` (polarizer angle + capture sequencing), ``rig`` (the devices and the capture
schedule the driver node runs, without ROS), ``commands`` (the ``politof`` subcommands).
Nothing here imports ROS or the command line."""
