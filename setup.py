"""catkin installs the pure-Python package through catkin_pkg (ROS 1 convention); every
package under politof_node/ is found, so a new subpackage cannot be left out of an install."""
from setuptools import find_packages, setup
from catkin_pkg.python_setup import generate_distutils_setup

setup(**generate_distutils_setup(
    packages=find_packages(include=['politof_node', 'politof_node.*']),
    package_dir={'': '.'},
))
