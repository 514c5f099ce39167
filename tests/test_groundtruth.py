"""Tests of bench/groundtruth (Blender ground-truth renderer).

The rendered clips are cached in build/test_cache/ (bench/groundtruth skips the
render when the key matches), so only the first run pays for Blender.
Tests needing ../shared/data or Blender skip when those are missing, and fail
instead when CI=true.
"""
import importlib.machinery
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOOL = os.path.join(REPO, "bench", "groundtruth")
CACHE = os.path.join(REPO, "build", "test_cache")
SHARED = os.environ.get("KAGEMUSHA_SHARED_DATA") or os.path.join(REPO, "..", "shared", "data")
WALK_BVH = os.path.join(SHARED, "mocap", "cmu_02_01_walk.bvh")
BLENDER = os.environ.get("BLENDER", "/usr/bin/blender")
IN_CI = os.environ.get("CI", "").lower() == "true"

sys.path.insert(0, os.path.join(REPO, "bench", "gt"))
sys.path.insert(0, os.path.join(REPO, "addon"))
from kagemusha.core import bvh as bvhlib  # noqa: E402
from geometry import project, swing       # noqa: E402

cv2 = pytest.importorskip("cv2")


def missing(reason):
    if IN_CI:
        pytest.fail(reason + " (CI=true)")
    pytest.skip(reason)


def need_blender():
    if not os.access(BLENDER, os.X_OK) or not shutil.which("ffmpeg"):
        missing("blender or ffmpeg not installed")


def need_shared_data():
    if not os.path.isfile(WALK_BVH) or not os.path.isfile(os.path.join(SHARED, "makehuman", "base.obj")):
        missing("shared data not found at %s" % SHARED)


def run_tool(*args, env=None):
    start = time.time()
    result = subprocess.run([sys.executable, TOOL] + list(args), capture_output=True, text=True,
                            env=dict(os.environ, **(env or {})))
    return result, time.time() - start


MAKEHUMAN_ARGS = ["--bvh", WALK_BVH, "--seed", "3", "--frames", "40:64", "--fps", "30", "--size", "320x180",
                  "--cameras", "4", "-o", os.path.join(CACHE, "walk_320")]
PROCEDURAL_ARGS = ["--actor", "procedural", "--seed", "5", "--frames", "0:6", "--fps", "24", "--size", "320x180",
                   "--cameras", "2", "-o", os.path.join(CACHE, "procedural_320")]


@pytest.fixture(scope="module")
def walk_clip():
    need_blender()
    need_shared_data()
    result, _ = run_tool(*MAKEHUMAN_ARGS)
    assert result.returncode == 0, result.stderr[-3000:]
    return load_clip(MAKEHUMAN_ARGS[-1])


@pytest.fixture(scope="module")
def procedural_clip():
    need_blender()
    # the procedural actor must not need ../shared/data at all
    result, _ = run_tool(*PROCEDURAL_ARGS, env={"KAGEMUSHA_SHARED_DATA": "/nonexistent"})
    assert result.returncode == 0, result.stderr[-3000:]
    return load_clip(PROCEDURAL_ARGS[-1])


def load_clip(folder):
    read = lambda name: json.load(open(os.path.join(folder, name)))
    clip = {"dir": folder, "calib": read("calibration.json"), "j3d": read("joints3d.json"),
            "j2d": read("joints2d.json"), "meta": read("meta.json")}
    clip["cams"] = [c["name"] for c in clip["calib"]["cameras"]]
    return clip


def read_mask(clip, cam, frame):
    path = os.path.join(clip["dir"], "masks", cam, "%06d.png" % frame)
    return cv2.imread(path, cv2.IMREAD_GRAYSCALE)


def read_video(path):
    capture = cv2.VideoCapture(path)
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame)


def joints_in_mask_fraction(uv, mask, dilate_px=2):
    grown = cv2.dilate(mask, np.ones((2 * dilate_px + 1,) * 2, np.uint8))
    h, w = mask.shape
    px = np.round(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    hits = grown[px[inside, 1], px[inside, 0]] > 127
    return hits.mean() if len(hits) else 1.0, int(inside.sum())


# --- pure Python parts (no Blender) ------------------------------------------------------

def test_slerp_halfway_between_two_rotations():
    a = bvhlib.matrix_to_quaternion(np.eye(3))
    b = bvhlib.matrix_to_quaternion(bvhlib.axis_rotation("Z", 90.0))
    mid = bvhlib.quaternion_to_matrix(bvhlib.slerp(a, b, 0.5))
    assert np.allclose(mid, bvhlib.axis_rotation("Z", 45.0), atol=1e-9)


def test_source_times_cover_half_open_range():
    times = bvhlib.source_times(40, 64, 120.0, 30.0)
    assert times.tolist() == [40, 44, 48, 52, 56, 60]


def test_swing_turns_a_into_b():
    rot = swing([0, 0, 1], [1, 1, 0])
    assert np.allclose(rot @ [0, 0, 1], np.array([1, 1, 0]) / np.sqrt(2))


def test_bvh_parser_reads_walk_skeleton():
    need_shared_data()
    motion = bvhlib.load(WALK_BVH)
    assert len(motion.joints) == 31 and motion.joints[0].name == "Hips"
    assert abs(motion.fps - 120.0) < 0.01 and len(motion.frames) == 343


def test_bad_arguments_fail_clearly(tmp_path):
    result, _ = run_tool("--bvh", str(tmp_path / "nope.bvh"), "--frames", "0:10", "--fps", "30",
                         "--size", "320x180", "-o", str(tmp_path / "out"))
    assert result.returncode != 0 and "not found" in result.stderr
    if os.path.isfile(WALK_BVH):
        result, _ = run_tool("--bvh", WALK_BVH, "--frames", "50:10", "--fps", "30", "--size", "320x180",
                             "-o", str(tmp_path / "out"))
        assert result.returncode != 0 and "frame range" in result.stderr
        result, _ = run_tool("--bvh", WALK_BVH, "--frames", "0:100000", "--fps", "30", "--size", "320x180",
                             "-o", str(tmp_path / "out"))
        assert result.returncode != 0 and "beyond" in result.stderr
    assert not (tmp_path / "out").exists()


# --- rendered clip -----------------------------------------------------------------------

def test_outputs_complete(walk_clip):
    clip = walk_clip
    n = len(clip["j3d"]["frames"])
    assert n == 6 and clip["j3d"]["fps"] == 30
    assert {"Head", "Neck", "LeftArm", "LeftForeArm", "LeftHand", "LeftUpLeg", "LeftLeg", "LeftFoot",
            "HeadTop"} <= set(clip["j3d"]["joints"])
    for cam in clip["calib"]["cameras"]:
        assert cam["image_size"] == [320, 180] and len(cam["dist"]) == 5
        assert np.allclose(np.array(cam["R"]) @ np.array(cam["R"]).T, np.eye(3), atol=1e-6)
        assert np.linalg.det(cam["R"]) > 0, "R is a reflection"
        name = cam["name"]
        for f in range(n):
            mask = read_mask(clip, name, f)
            assert mask.shape == (180, 320) and set(np.unique(mask)) <= {0, 255}
            assert (mask > 0).sum() > 50, "actor hardly visible in %s frame %d" % (name, f)
        assert len(read_video(os.path.join(clip["dir"], name + ".mp4"))) == n
        assert os.path.isfile(os.path.join(clip["dir"], name + "_plate.png"))
    appearance = json.load(open(os.path.join(clip["dir"], "appearance.json")))
    assert "shirt" in appearance["description"]
    assert os.path.isfile(os.path.join(clip["dir"], "contact_sheet.png"))


def check_joints_inside_masks(clip):
    for cam in clip["cams"]:
        uv_frames = np.array(clip["j2d"]["cameras"][cam]["uv"])
        for f, uv in enumerate(uv_frames):
            fraction, _ = joints_in_mask_fraction(uv, read_mask(clip, cam, f))
            assert fraction == 1.0, "%s frame %d: only %.0f%% of joints inside the mask" % (cam, f, 100 * fraction)


def test_joints_fall_inside_masks(walk_clip):
    check_joints_inside_masks(walk_clip)


def test_procedural_joints_fall_inside_masks(procedural_clip):
    check_joints_inside_masks(procedural_clip)


def test_reprojection_matches_exported_2d(walk_clip):
    points = np.array(walk_clip["j3d"]["frames"])
    for cam in walk_clip["calib"]["cameras"]:
        uv, depth = project(points, cam["K"], cam["R"], cam["t"], cam["dist"])
        exported = np.array(walk_clip["j2d"]["cameras"][cam["name"]]["uv"])
        assert np.abs(uv - exported).max() < 0.5
        assert (depth > 0).all(), "joints behind the camera: wrong z convention"


def test_mirrored_or_flipped_projection_would_not_match_masks(walk_clip):
    """A flipped camera convention puts many joints outside the rendered silhouette."""
    clip = walk_clip
    for cam in clip["cams"]:
        w, h = 320, 180
        flipped_scores, centroid_errors = [], []
        for f, uv in enumerate(np.array(clip["j2d"]["cameras"][cam]["uv"])):
            mask = read_mask(clip, cam, f)
            for flipped in (np.c_[w - 1 - uv[:, 0], uv[:, 1]], np.c_[uv[:, 0], h - 1 - uv[:, 1]]):
                flipped_scores.append(joints_in_mask_fraction(flipped, mask, 0)[0])
            ys, xs = np.nonzero(mask)
            centroid_errors.append(np.hypot(xs.mean() - uv[:, 0].mean(), ys.mean() - uv[:, 1].mean()))
        assert np.mean(flipped_scores) < 0.6, "masks are symmetric enough to hide a flipped camera"
        assert np.median(centroid_errors) < 0.08 * w


def plate_difference(frame, plate, mask, grow_px=4):
    """Grey-level difference outside the dilated mask.

    Grey (luma) because H.264 yuv420p halves the chroma resolution, which alone
    changes colour edges (floor checks) by 20+ levels in RGB.
    """
    grown = cv2.dilate(mask, np.ones((2 * grow_px + 1,) * 2, np.uint8))
    outside = grown == 0
    grey = lambda image: cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.int16)
    diff = np.abs(grey(frame) - grey(plate))[outside]
    return diff.mean(), np.percentile(diff, 99)


def test_clean_plate_matches_video_outside_mask(walk_clip):
    clip = walk_clip
    plates = {c: cv2.imread(os.path.join(clip["dir"], c + "_plate.png")) for c in clip["cams"]}
    for i, cam in enumerate(clip["cams"]):
        frames = read_video(os.path.join(clip["dir"], cam + ".mp4"))
        for f, frame in enumerate(frames):
            mean, p99 = plate_difference(frame, plates[cam], read_mask(clip, cam, f))
            assert mean < 3.0 and p99 < 10, "%s frame %d: plate differs (mean %.2f, p99 %.1f)" % (cam, f, mean, p99)
        other = clip["cams"][(i + 1) % len(clip["cams"])]
        mean, _ = plate_difference(frames[0], plates[other], read_mask(clip, cam, 0))
        assert mean > 8.0, "the plate of %s would pass for %s: test too weak" % (other, cam)


def test_second_run_is_cached(walk_clip):
    result, seconds = run_tool(*MAKEHUMAN_ARGS)
    assert result.returncode == 0 and "up to date" in result.stderr
    assert seconds < 10
    key = open(os.path.join(walk_clip["dir"], ".gt_key")).read().strip()
    assert len(key) == 64
    assert not [d for d in os.listdir(CACHE) if ".tmp-" in d or ".old-" in d]


def check_left_is_left(clip):
    """The joint called Left* is on the person's left (catches a mirrored BVH/axis conversion)."""
    names = clip["j3d"]["joints"]
    p = np.array(clip["j3d"]["frames"])
    at = lambda name: p[:, names.index(name)]
    facing = np.mean([at(s + "ToeBase") - at(s + "Foot") for s in ("Left", "Right")], axis=0)
    left_of_facing = np.cross([0.0, 0.0, 1.0], facing)
    hips = np.sum((at("LeftUpLeg") - at("RightUpLeg")) * left_of_facing, axis=1)
    shoulders = np.sum((at("LeftArm") - at("RightArm")) * left_of_facing, axis=1)
    assert (hips > 0).all() and (shoulders > 0).all()
    assert (at("HeadTop")[:, 2] > at("Hips")[:, 2]).all() and (at("Hips")[:, 2] > at("LeftFoot")[:, 2]).all()


def test_left_is_left_and_up_is_up(walk_clip):
    check_left_is_left(walk_clip)


def test_procedural_left_is_left(procedural_clip):
    check_left_is_left(procedural_clip)


def test_interrupted_run_leaves_no_complete_folder(tmp_path):
    need_blender()
    out = tmp_path / "clip"
    command = [sys.executable, TOOL, "--actor", "procedural", "--frames", "0:4", "--fps", "24",
               "--size", "64x48", "--cameras", "1", "-o", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    time.sleep(3)
    os.killpg(process.pid, 15)          # our own process group only
    process.wait(timeout=30)
    assert not out.exists(), "an interrupted render must not leave DIR"
