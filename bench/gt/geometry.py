"""Small rotation helpers shared by the retargeting and camera code (numpy only)."""
import numpy as np

from kagemusha.core.rig import swing  # noqa: F401  (the scripts that import this put addon/ on sys.path)

# BVH files are +Y up, +Z forward; Blender is +Z up and the MakeHuman actor faces -Y.
# (x, y, z)_bvh -> (x, -z, y)_blender is a proper rotation (+90 deg about X).
BVH_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def normalized(v):
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n < 1e-12, 1.0, n)


def look_at_rotation(eye, target, up=(0.0, 0.0, 1.0)):
    """Blender camera-to-world rotation: camera -Z towards target, +Y roughly up."""
    forward = normalized(np.asarray(target, float) - np.asarray(eye, float))
    right = normalized(np.cross(forward, up))
    cam_up = np.cross(right, forward)
    return np.column_stack([right, cam_up, -forward])


def blender_to_opencv_extrinsics(cam_to_world_rot, cam_position):
    """World->camera R, t in OpenCV axes (x right, y down, z forward).

    Blender camera axes are x right, y up, looking down -z, so the OpenCV camera
    axes are (x, -y, -z) of Blender's.
    """
    flip = np.diag([1.0, -1.0, -1.0])
    rotation = flip @ np.asarray(cam_to_world_rot).T
    translation = -rotation @ np.asarray(cam_position, float)
    return rotation, translation


def project(points, K, R, t, dist=(0, 0, 0, 0, 0)):
    """OpenCV pinhole projection with (k1, k2, p1, p2, k3) distortion; points (...,3)."""
    p = np.asarray(points, float) @ np.asarray(R).T + np.asarray(t)
    x, y = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = np.asarray(K)
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return np.stack([u, v], axis=-1), p[..., 2]
