"""Procedures that measure the constants of config/calibration.yaml (and the camera_info
YAML) from captures; ``politof calibrate <procedure>`` runs them (docs/CALIBRATION.md).

One module per procedure, each a pure function from captures and the calibration they are
read with to a :class:`~.common.Result` (the keys it measured, what it measured with
uncertainties): ``intrinsics``, ``phase`` (tap order, sign, offset, wiggling table),
``light_offset``, ``k0``, ``fog_geometry``, ``alpha``, ``polarizer_zero``, ``robust`` (the
robust estimator's k0_in_fog and forward-delay table). ``wiggle`` holds
the correction the wiggling table describes (:func:`apply_wiggle`); the ``politof calibrate``
command is :mod:`politof_node.cli.calibrate`.
"""
from .common import CalibrationError, Measured, Result, update_calibration_file
from .wiggle import apply_wiggle, correct_depth

__all__ = ["CalibrationError", "Measured", "Result", "update_calibration_file", "apply_wiggle",
           "correct_depth"]
