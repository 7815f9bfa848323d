"""``validate --deep`` of a frame's depth_sensor.exr (config ``sensor``) against its exact depth.

The sensor depth was made by matching two infrared renders, a route that never reads the exact
depth, so agreeing with it where both are valid is evidence for both: the median inverse-depth
error (a disparity error, so distance-free) stays under the preset's bound; the sensor never
reports depth where the exact render saw nothing; a sensor that sees almost nothing is broken.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fileio import read_depth_exr
from ..layout import SENSOR_DEPTH_FILE

MIN_VALID = 0.1  # the share of exact-depth pixels the sensor must measure
MIN_PIXELS = 100  # fewer valid pixels in both: no error statistic


def check_sensor_depth(frame_dir: Path, depth: np.ndarray, sensor, rep, where: str) -> dict | None:
    """The frame's sensor figures (valid share, median inverse-depth error) or None where it has
    none; failures go to ``rep``. ``sensor``: scene.json's sensor section (None: the scene has none)."""
    path = frame_dir / SENSOR_DEPTH_FILE
    if sensor is None:
        if path.exists():
            rep.fail(where, f"{SENSOR_DEPTH_FILE} present but scene.json has no sensor", check="sensor_file")
        return None
    try:
        sensed = read_depth_exr(path)
    except (OSError, ValueError, RuntimeError) as e:
        rep.fail(where, f"{SENSOR_DEPTH_FILE}: cannot be read ({e})", check="sensor_file")
        return None
    if sensed.shape != depth.shape or not np.isfinite(sensed).all() or (sensed < 0).any():
        rep.fail(where, f"{SENSOR_DEPTH_FILE}: shape {sensed.shape} (depth {depth.shape}) or values not finite "
                        "and >= 0", check="sensor_file")
        return None
    phantom = int(((sensed > 0) & (depth <= 0)).sum())
    if phantom:
        rep.fail(where, f"{SENSOR_DEPTH_FILE}: {phantom} pixels with sensor depth where the exact depth is 0",
                 check="sensor_phantom", value=phantom, limit=0)
    both = (sensed > 0) & (depth > 0)
    valid = float(both.sum() / max(1, (depth > 0).sum()))
    if valid < MIN_VALID:
        rep.fail(where, f"{SENSOR_DEPTH_FILE}: the sensor measured {valid * 100:.1f}% of the pixels (< "
                        f"{MIN_VALID * 100:.0f}%)", check="sensor_valid", value=valid, limit=MIN_VALID)
    if both.sum() < MIN_PIXELS:
        return {"valid": valid, "inverse_error": None}
    err = float(np.median(np.abs(1.0 / sensed[both] - 1.0 / depth[both])))
    rig = sensor.rig()
    bound = rig.preset.inverse_depth_bound(rig.width)
    if err >= bound:
        rep.fail(where, f"{SENSOR_DEPTH_FILE}: median inverse-depth error {err:.4f} /m against the exact depth "
                        f"(the {sensor.preset} bound {bound:.4f})", check="sensor_error", value=err, limit=bound)
    return {"valid": valid, "inverse_error": err}
