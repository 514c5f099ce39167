"""The keypoint network (tools/setup_keypoints.py, docs/keypoints.md) on Blender ground truth.

The model is part of the README's set-up (tools/install_deps.sh runs the setup); under CI a missing
model fails these tests, elsewhere they skip with the reason.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, require

# The 12 limb joints: CMU name in joints2d.json -> BlazePose landmark index.
LIMB_KEYPOINTS = {"LeftArm": 11, "RightArm": 12, "LeftForeArm": 13, "RightForeArm": 14, "LeftHand": 15,
                  "RightHand": 16, "LeftUpLeg": 23, "RightUpLeg": 24, "LeftLeg": 25, "RightLeg": 26,
                  "LeftFoot": 27, "RightFoot": 28}


def mirrored(name):
    return name.replace("Left", "#").replace("Right", "Left").replace("#", "Right")


@pytest.fixture(scope="module")
def keypoint_model(native):
    model = native.keypoint_model()
    require(model is not None, "the keypoint model is not installed (tools/setup_keypoints.py)")
    return model


def frames_with_masks(native, clip, stride):
    import cv2
    capture = cv2.VideoCapture(os.path.join(clip, "cam1.mp4"))
    index = 0
    while True:
        ok, image = capture.read()
        if not ok:
            return
        mask = native.read_mask(os.path.join(clip, "masks", "cam1", "%06d.png" % index))
        if index % stride == 0 and mask.max() > 0:
            yield index, image, mask
        index += 1


def test_keypoints_find_the_labelled_joints_of_the_ground_truth_walk(native, walk_clip, keypoint_model):
    truth = json.load(open(os.path.join(walk_clip, "joints2d.json")))
    uv, names = np.array(truth["cameras"]["cam1"]["uv"]), truth["joints"]
    errors, swapped, frames = [], 0, 0
    for index, image, mask in frames_with_masks(native, walk_clip, 3):
        ys, xs = np.nonzero(mask)
        box = [int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1]
        found = native.detect_keypoints(image, box, keypoint_model)
        assert found["presence"] > 0.9
        points = np.array(found["points"])
        assert points.shape == (33, 3)
        height = float(np.ptp(ys))
        own = np.mean([np.linalg.norm(points[k, :2] - uv[index, names.index(j)]) for j, k in LIMB_KEYPOINTS.items()])
        other = np.mean([np.linalg.norm(points[LIMB_KEYPOINTS[mirrored(j)], :2] - uv[index, names.index(j)])
                         for j in LIMB_KEYPOINTS])
        errors.append(own / height)
        swapped += other < own
        frames += 1
    assert frames >= 20
    # BlazePose's landmarks are anatomical, the ground truth's CMU bone heads: a few per cent apart.
    assert np.median(errors) < 0.05, "median limb-joint error %.3f body heights" % np.median(errors)
    assert swapped <= frames // 10, "left and right exchanged on %d of %d frames" % (swapped, frames)


def test_keypoint_stage_and_initial_pose_use_them(native, walk_clip, keypoint_model, tmp_path):
    take = str(tmp_path / "take")
    native.extract_silhouettes(os.path.join(walk_clip, "cam1.mp4"), take, frames="0:40",
                               mattes=os.path.join(walk_clip, "masks", "cam1"),
                               calibration=os.path.join(walk_clip, "calibration.json"), camera="cam1")
    result = subprocess.run([sys.executable, str(REPO / "kagemusha"), "keypoints", take, "-q"],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["frames"] == 40 and report["presence_median"] > 0.9
    manifest = native.read_take(take)
    assert native.validate_take(take) == []
    assert all(len(f["keypoints"]["points"]) == 33 for f in manifest["frames"])
    stage = next(s for s in manifest["stages"] if s["name"] == "keypoints")
    assert stage["settings"]["model_sha256"] == native.sha256_file(keypoint_model)

    init = native.estimate_take_initial_pose(take, stride=4)
    assert init["keypoint_frames"] == init["frames"] == 10
    without = native.estimate_take_initial_pose(take, output=str(tmp_path / "plain"), stride=4, keypoints=False)
    assert without["keypoint_frames"] == 0
    # The kept readings agree with the keypoints: their mean joint distance is a few per cent of the height.
    errors = [f["pose"]["keypoints"]["error"] for f in native.read_take(take)["frames"] if f["pose"]]
    assert len(errors) == 10 and np.median(errors) < 0.05


def test_keypoints_verb_says_what_to_do_without_a_model(tmp_path):
    env = dict(os.environ, KAGEMUSHA_KEYPOINT_MODEL="")
    result = subprocess.run([sys.executable, str(REPO / "kagemusha"), "keypoints", str(tmp_path), "-q"],
                            capture_output=True, text=True, env=env)
    assert result.returncode == 2
    assert "setup_keypoints.py" in result.stderr


def test_converter_reproduces_the_installed_model(native, keypoint_model, tmp_path):
    """tools/setup_keypoints.py run again from the npm package's TFLite file gives the same network."""
    import cv2
    cache = os.path.join(os.path.expanduser("~"), ".cache", "kagemusha")
    cache = os.environ.get("KAGEMUSHA_CACHE", cache)
    tflite = os.path.join(cache, "npm", "node_modules", "@mediapipe", "pose", "pose_landmark_heavy.tflite")
    require(os.path.isfile(tflite), "the npm package is not in the cache (%s)" % tflite)
    env = dict(os.environ, KAGEMUSHA_CACHE=str(tmp_path))
    result = subprocess.run([sys.executable, str(REPO / "tools" / "setup_keypoints.py"), "--tflite", tflite],
                            capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr
    rebuilt = tmp_path / "models" / "blazepose_landmark_heavy.onnx"
    info = json.load(open(tmp_path / "models" / "blazepose_landmark_heavy.json"))
    assert info["sha256"] == native.sha256_file(str(rebuilt))
    x = np.random.default_rng(3).random((1, 3, 256, 256), dtype=np.float32)
    outputs = []
    for path in (keypoint_model, str(rebuilt)):
        net = cv2.dnn.readNetFromONNX(path)
        net.setInput(x)
        outputs.append(net.forward(["landmarks", "segmentation"]))
    for a, b in zip(*outputs):
        assert np.array_equal(a, b)


KARATE_CLIP = REPO / "build" / "test_cache" / "karate_30fps"


@pytest.fixture(scope="module")
def karate_clip(native, shared_data, blender_binary):
    """One second of CMU karate (kicks and punches: poses the silhouette database does not hold), rendered
    once (Workbench, 480x270, 30 fps, one camera) and cached."""
    args = ["--bvh", str(shared_data / "mocap" / "cmu_135_acrnn04_martial_arts.bvh"), "--seed", "15",
            "--frames", "300:420", "--fps", "30", "--size", "480x270", "--cameras", "1", "--engine", "workbench",
            "-o", str(KARATE_CLIP)]
    result = subprocess.run([sys.executable, str(REPO / "bench" / "groundtruth")] + args, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    return str(KARATE_CLIP)


def test_keypoint_poses_fix_the_limbs_the_silhouette_reading_gets_wrong(native, karate_clip, keypoint_model, tmp_path):
    """Where the database's reading disagrees with the network's 3D guess, the pose lifted from that guess is
    nearer the truth, and the tracker that follows it ends far nearer than one that does not."""
    from kagemusha.core import evaluation, export
    take = str(tmp_path / "take")
    native.extract_silhouettes(os.path.join(karate_clip, "cam1.mp4"), take,
                               mattes=os.path.join(karate_clip, "masks", "cam1"),
                               calibration=os.path.join(karate_clip, "calibration.json"), camera="cam1")
    native.detect_take_keypoints(take)
    report = native.estimate_take_initial_pose(take)
    assert native.validate_take(take) == []
    manifest = native.read_take(take)
    truth = json.load(open(os.path.join(karate_clip, "joints3d.json")))
    shape, names = manifest["body_model"], native.cmu_joint_names()
    wanted = export.joints_document(native, manifest)["joints"]
    rows = [names.index(n) for n in wanted]

    def error(pose, index):
        joints = np.asarray(native.model_joints(pose, shape))[rows]
        target = evaluation.select_joints(truth["frames"][index], truth["joints"], wanted)
        return evaluation.aligned_joint_errors(joints, target, wanted).mean() * 1000

    lifted = [(error(f["pose"], f["index"]), error(f["pose"]["keypoint_pose"], f["index"]))
              for f in manifest["frames"] if f["pose"] and "keypoint_pose" in f["pose"]]
    assert report["keypoint_poses"] == len(lifted) >= report["frames"] // 2, report
    reading, keypoint_pose = np.median(lifted, axis=0)
    assert keypoint_pose < 0.75 * reading, "keypoint poses %.0f mm against the readings' %.0f" % (keypoint_pose, reading)
    assert np.mean([b < a for a, b in lifted]) >= 0.8

    def tracked_error(**options):
        out = str(tmp_path / "tracked")
        native.track_take(take, output=out, **options)
        doc = export.joints_document(native, native.read_take(out))
        return np.median([evaluation.aligned_joint_errors(np.asarray(j), evaluation.select_joints(
            truth["frames"][i], truth["joints"], doc["joints"]), doc["joints"]).mean() * 1000
            for i, j in zip(doc["frame_indices"], doc["frames"]) if j is not None])
    # The default tracker (the pose prior on) ends far below the readings; the keypoint poses' own
    # worth shows without the prior, which on its own also holds back some of the readings' errors.
    tracked = tracked_error()
    assert tracked < 0.65 * reading, "tracked %.0f mm, the readings %.0f" % (tracked, reading)
    no_prior = {"pose_prior_weight": 0.0}
    following = tracked_error(settings=no_prior)
    ignoring = tracked_error(settings=no_prior, use_keypoint_poses=False)
    assert following < 0.7 * ignoring, "tracked %.0f mm with the keypoint poses, %.0f without" % (following, ignoring)
