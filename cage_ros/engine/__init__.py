"""
The caging engine: geometry, C-obstacles, connectivity, escape paths and proofs.

Plain numpy/scipy (and the C kernel ``_kernels.c``); it never imports rclpy, nor any other
part of cage_ros (:mod:`cage_ros.model`, :mod:`cage_ros.ros`, :mod:`cage_ros.tools`).
:func:`cage_ros.engine.query.check_cage` answers one query; its types and defaults are in
:mod:`cage_ros.engine.result`, below both :mod:`cage_ros.engine.nominal` (the paper's
method) and :mod:`cage_ros.engine.certify` (certified mode).
"""
