"""politof_node: depth through scattering media with a polarimetric iToF camera.

Layout (everything except ``politof_node.ros`` is the pure core: numpy, scipy, OpenCV,
pyserial and pyusb only, never rospy):

- ``units``        constants and the one place for every unit conversion
- ``capture``      the capture file format (``.npz``) and its validation
- ``config``       calibration and estimator settings (YAML) as dataclasses
- ``phasor``       taps to phasor and offset, ambient subtraction, multi-angle fit
- ``geometry``     pixel rays, fog-start phase phi0, path length to range and depth, point clouds
- ``estimator``    scattering state from a parallel+cross pair (``sigma``, ``state``); descattering
                   of a cross frame (``descatter``); the decay functions of the seed paper (E1,
                   g(u), J(k)) and their inversion (``model``); the robust options (``options``)
- ``methods``      every depth method by name, with the same two steps (``registry``): the
                   estimator, conventional ToF, the robust variants and the ``baselines``
- ``dehaze``       instant dehazing with polarization (second seed paper)
- ``stream``       the streaming core: pairs parallel and cross frames, keeps the newest state
- ``sim``          physical simulator of foggy polarimetric captures with ground truth
- ``devices``      K10CR1 stage (APT) and MLX75027 sensor (USB bridge) drivers and emulators
- ``calibration``  procedures that measure every constant the estimator needs
- ``regions``      the image regions depth is scored on (the seed paper's centre crop)
- ``evaluate``     depth accuracy against ground truth, tables and figures
- ``cli``          the ``politof`` command and the offline tools behind it (calibration
                   commands, ablation, timing, speed benchmark, paired report)
- ``ros``          thin ROS 1 node shells (the only modules that import rospy)
"""

__version__ = "0.1.0"
