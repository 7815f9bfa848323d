"""The sensor stage: depth as an active stereo camera (Intel RealSense D415, D435) measures it.

Two infrared views rendered from the sensor's imagers under its dot projector (the render
stage's ``BlenderSession.render_infrared``) are matched here with OpenCV's semi-global matcher
and the depth is re-projected into the colour camera, as RealSense's aligned depth is. The
labels stay those of the colour camera's exact render; only ``depth_sensor.exr`` is measured.
"""
