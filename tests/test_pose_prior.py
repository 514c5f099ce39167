"""The tracker's learned joint-angle prior (native/src/model/pose_prior.cpp, built by
tools/build_pose_prior.py from the shared CMU clips, the ground truth's source takes held out)."""
import subprocess
import sys

import numpy as np

from conftest import REPO


def fitted_poses(path, step):
    """The prior builder's own fit of a clip (imported here, once the `native` fixture has found the module)."""
    sys.path.insert(0, str(REPO / "tools"))
    from build_pose_prior import fitted_poses as fit_clip
    return [fit["pose"] for fit in fit_clip(path, step)]


def jittered(native, pose, rng, sigma):
    joints = {part: list(np.asarray(v) + rng.normal(0.0, sigma, 3)) for part, v in pose["joints"].items()}
    return native.clamp_pose_to_limits({**pose, "joints": joints})


def test_held_out_walk_costs_less_than_the_same_poses_jittered(native, shared_data):
    # CMU 02_01 (the ground truth's walk) is not among the prior's clips.
    path = shared_data / "mocap" / "cmu_02_01_walk.bvh"
    poses = fitted_poses(path, step=3)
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
