"""The tracker's learned joint-angle prior (native/src/model/pose_prior.cpp, built by
tools/build_pose_prior.py from the shared CMU clips, the ground truth's source takes held out)."""
import os
import subprocess
import sys

import numpy as np
import pytest

from kagemusha.core import mocap


def fitted_poses(native, path, step=3):
    clip = mocap.load_bvh(str(path), fps=30)
    joints = clip.joints
    legs = np.linalg.norm(joints[:, 8] - joints[:, 9], axis=1) + np.linalg.norm(joints[:, 9] - joints[:, 10], axis=1)
    joints = joints * (0.85 / np.median(legs))
    poses, start = [], None
    for frame in joints[::step]:
        start = native.fit_pose_to_joints([list(map(float, j)) for j in frame], start=start)["pose"]
        poses.append(start)
    return poses


def jittered(native, pose, rng, sigma):
    joints = {part: list(np.asarray(v) + rng.normal(0.0, sigma, 3)) for part, v in pose["joints"].items()}
    return native.clamp_pose_to_limits({**pose, "joints": joints})


def test_held_out_walk_costs_less_than_the_same_poses_jittered(native, shared_data):
    # CMU 02_01 (the ground truth's walk) is not among the prior's clips.
    path = shared_data / "mocap" / "cmu_02_01_walk.bvh"
    poses = fitted_poses(native, path)
    rng = np.random.default_rng(7)
    walk = np.array([native.pose_prior_cost(p) for p in poses])
    noisy = np.array([native.pose_prior_cost(jittered(native, p, rng, 0.4)) for p in poses])
    assert len(walk) > 20
    assert np.median(noisy) > np.median(walk) + 15.0, (np.median(walk), np.median(noisy))
    assert (noisy > walk).mean() > 0.9


def test_the_compiled_prior_is_what_the_tool_builds(native, shared_data, repo_root, tmp_path):
    out = tmp_path / "prior.inc"
    subprocess.run([sys.executable, str(repo_root / "tools" / "build_pose_prior.py"), "--mocap",
                    str(shared_data / "mocap"), "-o", str(out)], check=True, capture_output=True)
    compiled = (repo_root / "native" / "src" / "model" / "pose_prior_cmu.inc").read_text()
    assert out.read_text() == compiled, "rebuild the prior: /usr/bin/python3 tools/build_pose_prior.py"
