"""Cameras for re-filming a take (numpy only, no bpy): the source camera or a
calibration's named camera in Blender's terms, and new orbit viewpoints.

Blender cameras look down their local -Z with +Y up; OpenCV cameras look down
+Z with +Y down. All matrices here are 4x4 camera-to-world in Blender's world.
"""
import numpy as np

from . import rig

SENSOR_WIDTH_MM = 36.0


def opencv_camera_in_blender(camera, world):
    """Lens (mm, 36 mm sensor), shift_x, shift_y and camera-to-world of a take/calibration camera dict."""
    width, height = camera["image_size"]
    K = np.array(camera["K"], float)
    R, t = np.array(camera["R"], float), np.array(camera["t"], float)
    lens = K[0, 0] / width * SENSOR_WIDTH_MM
    # Principal point offset, in units of the larger image side.
    shift_x = -(K[0, 2] - (width - 1) / 2) / max(width, height)
    shift_y = (K[1, 2] - (height - 1) / 2) / max(width, height)
    matrix = np.eye(4)
    matrix[:3, :3] = world @ R.T @ np.diag([1.0, -1.0, -1.0])
    matrix[:3, 3] = world @ (-R.T @ t)
    return lens, shift_x, shift_y, matrix


def calibration_camera(native, calibration, name):
    """Camera `name` of a calibration JSON as a camera dict (image_size, K, dist, R, t); ValueError when the
    file has no such camera."""
    for c in native.read_calibration(calibration):
        if c.name == name:
            return {"image_size": [c.width, c.height], "K": np.array(c.K).tolist(),
                    "dist": np.array(c.dist).ravel().tolist(), "R": np.array(c.R).tolist(), "t": np.array(c.t).tolist()}
    raise ValueError(f"camera '{name}' is not in {calibration}")


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """Camera-to-world of a Blender camera at `eye` looking at `target`."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    matrix = np.eye(4)
    matrix[:3, :3] = np.column_stack([right, true_up, -forward])
    matrix[:3, 3] = eye
    return matrix


def orbit_camera(centre, source_eye, orbit_deg, elevation_deg, distance=None):
    """A camera `orbit_deg` around the vertical through `centre` from the source camera's side,
    `elevation_deg` above the centre's height, `distance` metres away (default: the source camera's)."""
    centre, source_eye = np.asarray(centre, float), np.asarray(source_eye, float)
    offset = source_eye - centre
    horizontal = np.hypot(offset[0], offset[1])
    radius = distance if distance else float(np.linalg.norm(offset))
    azimuth = np.arctan2(offset[1], offset[0]) + np.radians(orbit_deg) if horizontal > 1e-6 else np.radians(orbit_deg)
    elevation = np.radians(elevation_deg)
    eye = centre + radius * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                      np.sin(elevation)])
    return look_at(eye, centre)


def person_centre(manifest):
    """Mean pelvis position over the posed frames, in Blender's world."""
    world = rig.blender_from_take_world(manifest)
    roots = [f["pose"]["root_position"] for f in manifest["frames"] if f.get("pose")]
    if not roots:
        raise ValueError("the take has no posed frames")
    return world @ np.mean(np.array(roots, float), axis=0)


def lens_distortion_maps(camera, width, height, iterations=20):
    """What the camera's lens does to a pinhole render: (map_x, map_y), float32 width x height, for
    cv2.remap - for every pixel of the lens's image at width x height, where the pinhole render of the same
    camera (Blender's: no distortion) has it. None for a camera without distortion. `camera`: a take or
    calibration camera dict (image_size, K, dist in OpenCV's order k1 k2 p1 p2 k3)."""
    given = np.asarray(camera.get("dist") or [], float).ravel()
    if given.size > 5 and np.any(given[5:]):
        raise ValueError("only OpenCV's five-coefficient lens model (k1 k2 p1 p2 k3) can be rendered; the camera "
                         "has %d coefficients" % given.size)
    k1, k2, p1, p2, k3 = np.concatenate([given[:5], np.zeros(max(0, 5 - given.size))])
    if not any((k1, k2, p1, p2, k3)):
        return None
    K = np.array(camera["K"], float)
    s = width / camera["image_size"][0]
    fx, fy = K[0, 0] * s, K[1, 1] * s
    cx, cy = (K[0, 2] + 0.5) * s - 0.5, (K[1, 2] + 0.5) * s - 0.5  # pixel centres at integers
    ys, xs = np.mgrid[0:height, 0:width].astype(float)
    xd, yd = (xs - cx) / fx, (ys - cy) / fy
    x, y = xd.copy(), yd.copy()
    # The lens maps the undistorted point to the distorted one; inverted by fixed-point iteration (as
    # OpenCV's undistortPoints does), which converges for any lens a calibration would accept.
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / radial
        y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / radial
    return (x * fx + cx).astype(np.float32), (y * fy + cy).astype(np.float32)
