"""catkin installs the pure-Python package through catkin_pkg (ROS 1 convention)."""
from setuptools import setup
from catkin_pkg.python_setup import generate_distutils_setup

setup(**generate_distutils_setup(
    packages=['politof_node', 'politof_node.sim', 'politof_node.devices', 'politof_node.ros',
              'politof_node.estimator', 'politof_node.methods', 'politof_node.methods.baselines',
              'politof_node.robust', 'politof_node.calibration'],
    package_dir={'': '.'},
))
