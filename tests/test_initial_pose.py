"""Initial pose (silhouette database + per-part EKF) through the binding, the CLI and Blender.

Ground truth: a Blender render of the MakeHuman actor walking (CMU 02_01), 640x360, two
calibrated cameras, cached in build/test_cache/init_walk_640. The masks given to the stage
are the render's own, so these tests measure the initial pose, not the silhouettes.
"""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import require

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CACHE = os.path.join(REPO, "build", "test_cache")
SHARED = os.environ.get("KAGEMUSHA_SHARED_DATA") or os.path.join(REPO, "..", "shared", "data")
CLIP = os.path.join(CACHE, "init_walk_640")
GT_ARGS = ["--bvh", os.path.join(SHARED, "mocap", "cmu_02_01_walk.bvh"), "--seed", "11", "--frames", "40:184",
           "--fps", "15", "--size", "640x360", "--cameras", "2", "-o", CLIP]


@pytest.fixture(scope="module")
def clip(native, shared_data, blender_binary):
    result = subprocess.run([sys.executable, os.path.join(REPO, "bench", "groundtruth")] + GT_ARGS,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    return CLIP


@pytest.fixture(scope="module")
def database(native):
    return native.SilhouetteDatabase.build(poses=200)


def ground_truth(clip_dir):
    gt = json.load(open(os.path.join(clip_dir, "joints3d.json")))
    return np.array(gt["frames"]), gt["joints"]


def test_database_query_is_fast_and_finds_walking_poses(native, clip, database):
    import time
    cam = native.read_calibration(os.path.join(clip, "calibration.json"))[0]
    masks = [native.read_mask(os.path.join(clip, "masks", cam.name, "%06d.png" % f)) for f in range(0, 18, 3)]
    start = time.perf_counter()
    results = [database.query(m, 5) for m in masks for _ in range(5)]
    per_query_ms = (time.perf_counter() - start) / len(results) * 1000
    assert per_query_ms < 20, per_query_ms   # bench/init measures it properly; this only guards a collapse
    families = [database.entry(r[0][0])["family"] for r in results]
    assert sum(f in ("walking", "running", "standing", "lunging") for f in families) >= 0.6 * len(families), families
    # The coarse index returns what an exhaustive search returns.
    for m in masks:
        assert database.query(m, 1)[0][0] == database.query(m, 1, exhaustive=True)[0][0]


def test_initial_pose_on_ground_truth(native, clip, database):
    from kagemusha.core import evaluation
    frames, names = ground_truth(clip)
    cams = native.read_calibration(os.path.join(clip, "calibration.json"))
    matched, refined, flips, iou_gain = [], [], 0, []
    for cam in cams:
        for f in range(frames.shape[0]):
            mask = native.read_mask(os.path.join(clip, "masks", cam.name, "%06d.png" % f))
            r = native.estimate_initial_pose(mask, cam, database)
            truth = evaluation.select_joints(frames[f], names, r["joint_names"])
            est = np.array(r["refined_joints"])
            if evaluation.flip_kind(est, truth, r["joint_names"]) != "none":
                flips += 1
                continue
            matched.append(evaluation.aligned_joint_errors(np.array(r["matched_joints"]), truth).mean())
            refined.append(evaluation.aligned_joint_errors(est, truth).mean())
            iou_gain.append(r["iou_refined"] - r["iou_matched"])
            observed = sum(p["observed"] for p in r["parts"].values())
            assert observed >= 4, r["parts"]
    total = 2 * frames.shape[0]
    assert flips <= 0.4 * total, f"{flips} of {total} frames flipped"
    # Far better than chance (a wrong pose family is 250+ mm) on this walk.
    assert np.median(refined) < 0.16, np.median(refined)
    # The EKF pulls the model onto the silhouette.
    assert np.mean(iou_gain) > 0.01, np.mean(iou_gain)


@pytest.fixture(scope="module")
def init_take(native, clip, tmp_path_factory):
    take = str(tmp_path_factory.mktemp("init") / "take")
    run = [sys.executable, os.path.join(REPO, "kagemusha")]
    result = subprocess.run(run + ["silhouettes", os.path.join(clip, "cam1.mp4"), "-o", take, "-q",
                                   "--mattes", os.path.join(clip, "masks", "cam1"),
                                   "--calib", os.path.join(clip, "calibration.json"), "--camera", "cam1"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    db = str(tmp_path_factory.mktemp("db") / "small.kgsdb")
    native.SilhouetteDatabase.build(poses=150).save(db)
    result = subprocess.run(run + ["init", take, "-q", "--database", db], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    return take, json.loads(result.stdout), db


def test_cli_init_writes_poses_confidences_and_height(native, init_take, clip):
    take, report, _ = init_take
    manifest = native.read_take(take)
    assert native.validate_take(take) == []
    posed = [f for f in manifest["frames"] if f["pose"]]
    assert len(posed) == len(manifest["frames"])
    confident = [f["index"] for f in manifest["frames"] if "init_confident" in f["quality"]["flags"]]
    assert confident == report["confident_frames"] and len(confident) >= 1
    assert set(posed[0]["pose"]["part_confidence"]) >= {"torso", "head", "left_forearm", "right_foot"}
    # Calibrated camera, floor at z = 0: the height comes from the floor. The actor is 1.68 m.
    body = manifest["body_model"]
    assert body["height_source"] == "floor_plane", body
    assert 1.45 < body["height"] < 1.95, body["height"]
    stage = next(s for s in manifest["stages"] if s["name"] == "initial_pose")
    assert stage["summary"]["frames"] == len(posed)
    info = subprocess.run([sys.executable, os.path.join(REPO, "kagemusha"), "info", take], capture_output=True,
                          text=True)
    assert info.returncode == 0
    assert json.loads(info.stdout)["initial_pose"]["confident_frames"] == confident


def test_height_from_the_floor_without_confident_frames(native, init_take, tmp_path):
    """A person who jumps or turns on one spot may give no confident frame: every frame whose model
    fits its mask then votes on the height (lower quartile: feet in the air ask for more)."""
    take = str(tmp_path / "take")
    shutil.copytree(init_take[0], take)
    result = subprocess.run([sys.executable, os.path.join(REPO, "kagemusha"), "init", take, "-q",
                             "--confident", "1.01", "--database", init_take[2]], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    body = native.read_take(take)["body_model"]
    assert body["height_source"] == "floor_plane_all_frames", body
    assert 1.45 < body["height"] < 1.95, body["height"]  # the actor is 1.68 m


def test_cli_init_errors_are_clear(native, tmp_path):
    run = [sys.executable, os.path.join(REPO, "kagemusha"), "init"]
    result = subprocess.run(run + [str(tmp_path / "nope")], capture_output=True, text=True)
    assert result.returncode == 2 and "nope" in result.stderr
    (tmp_path / "bad.kgsdb").write_bytes(b"KGMSDB01" + b"\x05")
    result = subprocess.run(run + [str(tmp_path), "--database", str(tmp_path / "bad.kgsdb")], capture_output=True,
                            text=True)
    assert result.returncode == 2


def test_manual_initial_pose_in_blender(native, init_take, blender_binary, tmp_path):
    take, report, _ = init_take
    copy = str(tmp_path / "take")
    shutil.copytree(take, copy)
    frame = report["best_frame"]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "scripts")
    env["BLENDER_USER_CONFIG"] = str(tmp_path / "config")
    result = subprocess.run([blender_binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python",
                             os.path.join(REPO, "tests", "blender", "manual_init.py"), "--", copy, str(frame)],
                            capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0 and "MANUAL OK" in result.stdout, (result.stdout + result.stderr)[-4000:]


def test_rig_conversion_round_trips():
    from kagemusha.core import rig
    rng = np.random.default_rng(4)
    axes = {}
    for part in ("torso", "head", "left_forearm"):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        axes[part] = q * np.sign(np.linalg.det(q))
    pose = {"root_rotation": rng.normal(size=3).tolist(), "root_position": rng.normal(size=3).tolist(),
            "joints": {"head": [0.1, -0.2, 0.3], "left_forearm": [-1.1, 0.0, 0.0]}}
    world = rig.CAMERA_TO_Z_UP
    back = rig.bone_transforms_to_pose(rig.pose_to_bone_transforms(pose, axes, (0.0, 0.0, 0.1), world), axes,
                                       (0.0, 0.0, 0.1), world)
    assert np.allclose(rig.rotation_matrix(back["root_rotation"]), rig.rotation_matrix(pose["root_rotation"]))
    assert np.allclose(back["root_position"], pose["root_position"])
    for part in ("head", "left_forearm"):
        assert np.allclose(back["joints"][part], pose["joints"][part])
