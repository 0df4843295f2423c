"""cage_ros: decide whether a robot hand cages an object (6-D C-space discretisation).

The engine (everything but :mod:`cage_ros.node`) is plain numpy/scipy and never imports rclpy.
"""

__version__ = "0.1.0"
