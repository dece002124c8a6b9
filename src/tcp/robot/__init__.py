"""The robot's camera and body: the calibrated pinhole camera (:mod:`tcp.robot.camera`), its sRGB colour
space converted to CIELAB (:mod:`tcp.robot.color`) and the wheel geometry (:mod:`tcp.robot.geometry`).

Pure numerical kernels: imports nothing of tcp but :mod:`tcp.core.errors`.
"""
