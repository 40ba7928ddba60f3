"""ROS 1 adapters: the only modules of politof_node that import rospy.

Modules: ``conversions`` (numpy <-> Image / PointCloud2 / CameraInfo, REP 103/118),
``taps`` (PolarTaps encode/decode with validation), ``params`` (rosparam -> config
dataclasses, in one place), ``latest`` (newest-frame-wins slots), ``diagnostics``
(rate meters and counters for diagnostic_updater), the node modules ``driver_node``,
``processing_node`` (over :mod:`politof_node.stream`), ``cloud_node``; ``harness`` (a roscore on a free port and roslaunch in a process group, for
the tests, benchmarks and the main job); ``main_job`` runs the whole system headless.

The generated message and service modules (``politof_node.msg``, ``politof_node.srv``)
live in the catkin devel space, in a second ``politof_node`` directory on ``sys.path``.
When the source checkout comes first on ``sys.path`` (a Python started in the repository),
``politof_node`` resolves to the source package alone, so its ``__path__`` is extended here
to every ``politof_node`` directory on the path, the devel one included.
"""
import pkgutil as _pkgutil

import politof_node as _pkg

_pkg.__path__ = _pkgutil.extend_path(list(_pkg.__path__), _pkg.__name__)
