"""A 3D reference for a calibrated multi-camera recording: each camera's keypoints (the keypoint
stage's, BlazePose) triangulated into the 14 CMU joints of the ground truth's layout.

Used by bench/track to score a single-camera track in 3D on real footage. Robust to a view that
labels a limb wrongly: every pair of views proposes a point, the one most other views agree with
(reprojection within `inlier_px`) wins, and it is triangulated again from all its agreeing views.
The reference inherits the keypoints' own definition (anatomical landmarks, not bone heads: the
hips sit a few centimetres off the CMU hip joints) and their noise.
"""
import itertools

import cv2
import numpy as np

from kagemusha.core import evaluation  # the addon folder on sys.path, as bench/track sets it

# BlazePose points for the 14 CMU joints (Head: between the ears, Neck: between the shoulders).
CMU_POINTS = [(7, 8), (11, 12), (11,), (13,), (15,), (12,), (14,), (16,),
              (23,), (25,), (27,), (24,), (26,), (28,)]


class View:
    """One calibrated camera (a calibration JSON entry: K, dist, R, t with x_cam = R X + t)."""

    def __init__(self, camera):
        self.K = np.asarray(camera["K"], float)
        self.dist = np.asarray(camera["dist"], float)
        self.R = np.asarray(camera["R"], float)
        self.t = np.asarray(camera["t"], float).reshape(3)
        self.P = np.hstack([self.R, self.t.reshape(3, 1)])
        self.rvec = cv2.Rodrigues(self.R)[0]

    def normalised(self, pixel):
        return cv2.undistortPoints(np.asarray([[pixel]], float), self.K, self.dist).reshape(2)

    def project(self, X):
        return self.project_points(X).reshape(2)

    def project_points(self, X):
        """N x 3 world points -> N x 2 pixels (with the lens distortion)."""
        X = np.asarray(X, float).reshape(-1, 3)
        return cv2.projectPoints(X, self.rvec, self.t, self.K, self.dist)[0].reshape(-1, 2)


def _linear(observations):
    rows = []
    for view, pixel in observations:
        u = view.normalised(pixel)
        rows += [u[0] * view.P[2] - view.P[0], u[1] * view.P[2] - view.P[1]]
    v = np.linalg.svd(np.asarray(rows))[2][-1]
    return v[:3] / v[3]


def triangulate_point(observations, inlier_px):
    """observations: [(View, pixel)]; the point most views agree with, or None (fewer than 2 agree)."""
    best = None
    for a, b in itertools.combinations(range(len(observations)), 2):
        X = _linear([observations[a], observations[b]])
        agreeing = [o for o in observations if np.linalg.norm(o[0].project(X) - o[1]) < inlier_px]
        if len(agreeing) >= 2 and (best is None or len(agreeing) > len(best)):
            best = agreeing
    return _linear(best) if best else None


def triangulate_frame(keypoints_by_view, views, min_visibility=0.5, inlier_px=40.0):
    """14 x 3 joints (NaN where fewer than two views agree) from {view name: take keypoints}."""
    joints = np.full((len(CMU_POINTS), 3), np.nan)
    for j, points in enumerate(CMU_POINTS):
        located = []
        for p in points:
            observations = [(views[name], np.asarray(kp["points"][p][:2], float))
                            for name, kp in keypoints_by_view.items() if kp and kp["points"][p][2] >= min_visibility]
            X = triangulate_point(observations, inlier_px) if len(observations) >= 2 else None
            if X is None:
                break
            located.append(X)
        if len(located) == len(points):
            joints[j] = np.mean(located, axis=0)
    return joints


def aligned_errors(estimate, reference, names):
    """evaluation.aligned_joint_errors (hips together, the estimate scaled) over the joints the reference
    has (`names`: the 14 joints' names, in CMU_POINTS order); None without both hips or with fewer than 8."""
    estimate, reference = np.asarray(estimate, float), np.asarray(reference, float)
    known = ~np.isnan(reference).any(axis=1)
    kept = [n for n, k in zip(names, known) if k]
    if known.sum() < 8 or not all(h in kept for h in evaluation.HIPS):
        return None
    return evaluation.aligned_joint_errors(estimate[known], reference[known], kept)
