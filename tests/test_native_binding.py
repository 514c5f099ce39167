"""The pybind11 layer on real footage: video metadata, errors as Python
exceptions, silhouettes into a valid take, cancellation, take validation."""
import json
import os
import shutil

import numpy as np
import pytest

from conftest import require


def test_version_and_build_info(native):
    assert native.__version__.count(".") == 2
    info = native.build_info()
    assert info["opencv"].startswith("4.")
    assert info["take_format_version"] == str(native.take_format_version)


def test_video_reader_streams_shared_footage(native, shared_data):
    reader = native.VideoReader(shared_data / "videos" / "sports2d_demo3_run_side.mp4")
    info = reader.info
    assert (info["width"], info["height"], info["frame_count"]) == (480, 352, 47)
    assert info["fps"] == pytest.approx(29.97, abs=0.01)
    frames = list(reader)
    assert len(frames) == 47
    assert frames[0].shape == (352, 480, 3) and frames[0].dtype == np.uint8
    reader.seek(40)
    assert np.array_equal(reader.read(), frames[40])
    assert reader.read() is not None and reader.position == 42


def test_errors_become_python_exceptions(native, tmp_path):
    with pytest.raises(native.FileError, match="does not exist"):
        native.VideoReader(tmp_path / "missing.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(native.VideoError, match="empty"):
        native.VideoReader(tmp_path / "empty.mp4")
    (tmp_path / "text.mp4").write_text("hello")
    with pytest.raises(native.VideoError):
        native.VideoReader(tmp_path / "text.mp4")
    assert issubclass(native.VideoError, native.Error) and issubclass(native.Error, RuntimeError)


def test_calibration_loads_and_projects(native, shared_data):
    calib = shared_data / "calibration" / "pose2sim_single_opencv_pp_refined.json"
    cameras = native.read_calibration(calib)
    assert len(cameras) == 4
    doc = json.loads(calib.read_text())
    first = doc["cameras"][0]
    cam = native.load_camera(calib, first["name"])
    assert np.allclose(cam.K, np.array(first["K"]))
    # The projection is x = K (R X + t) without distortion at the optical axis.
    X = -cam.R.T @ cam.t + cam.R.T @ np.array([0.0, 0.0, 3.0])
    u, v = cam.project(X)
    assert u == pytest.approx(cam.K[0, 2], abs=1e-6) and v == pytest.approx(cam.K[1, 2], abs=1e-6)
    with pytest.raises(native.InputError, match="has:"):
        native.load_camera(calib, "no_such_camera")


def test_the_renders_lens_warp_inverts_the_cameras_projection(native, shared_data):
    """render's lens warp (views.lens_distortion_maps) for the real cam02 of the shared calibration: at the
    pixel where the native projection (through the lens) puts a point, the warp reads the pinhole render
    where a pinhole would put it - to a hundredth of a pixel, at full and at half size."""
    import sys
    import cv2

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "addon"))
    from kagemusha.core import views

    calib = shared_data / "calibration" / "pose2sim_single_opencv_pp_refined.json"
    cam = native.load_camera(calib, "cam02")
    record = {"image_size": [cam.width, cam.height], "K": cam.K.tolist(), "dist": np.ravel(cam.dist).tolist()}
    rng = np.random.default_rng(3)
    for scale in (1.0, 0.5):
        width, height = int(round(cam.width * scale)), int(round(cam.height * scale))
        map_x, map_y = views.lens_distortion_maps(record, width, height)
        worst, moved = 0.0, 0.0
        for _ in range(200):
            direction = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5), 1.0])
            X = cam.R.T @ (direction * rng.uniform(2.0, 6.0) - np.ravel(cam.t))
            u, v = np.array(cam.project(X)) * scale + 0.5 * scale - 0.5  # pixel centres at integers
            pinhole = cam.K @ direction
            pu, pv = pinhole[:2] / pinhole[2] * scale + 0.5 * scale - 0.5
            if not (1 <= u < width - 2 and 1 <= v < height - 2):
                continue
            read = [cv2.getRectSubPix(m, (1, 1), (float(u), float(v)))[0, 0] for m in (map_x, map_y)]
            worst = max(worst, np.hypot(read[0] - pu, read[1] - pv))
            moved = max(moved, np.hypot(u - pu, v - pv))
        assert worst < 0.01 and moved > 2 * scale, (scale, worst, moved)
    no_lens = dict(record, dist=[0.0] * 5)
    assert views.lens_distortion_maps(no_lens, 100, 100) is None
    with pytest.raises(ValueError, match="five-coefficient"):
        views.lens_distortion_maps(dict(record, dist=[0.1, 0, 0, 0, 0, 0.2, 0, 0]), 100, 100)


def test_silhouettes_on_real_footage_make_a_valid_take(native, shared_data, tmp_path):
    video = shared_data / "videos" / "sports2d_demo3_run_side.mp4"
    seen = []
    report = native.extract_silhouettes(video, tmp_path / "take", progress=lambda f, m: seen.append(f) or True)
    assert report["frames"] == 47
    assert seen[-1] == 1.0 and seen == sorted(seen)
    manifest = native.read_take(tmp_path / "take")
    assert manifest["format"] == "kagemusha-take"
    assert manifest["source"]["sha256"] == native.sha256_file(video)
    assert native.validate_take(tmp_path / "take") == []
    found = [f for f in manifest["frames"] if f["quality"]["person_found"]]
    # The runner crosses the frame and leaves it at about frame 33: found while
    # in view, and nothing invented on the empty fence afterwards.
    in_view = {f["index"] for f in found}
    assert len(in_view & set(range(0, 32))) >= 30
    assert not in_view & set(range(38, 47))
    assert not any("second_person" in f["quality"]["flags"] for f in manifest["frames"])
    # A runner in a 480x352 side view covers roughly 2-15 % of the frame.
    areas = [f["quality"]["mask_area"] for f in found]
    assert 0.01 < float(np.median(areas)) < 0.2
    mask = native.read_mask(tmp_path / "take" / found[20]["mask"])
    assert mask.shape == (352, 480) and set(np.unique(mask)) <= {0, 255}


def test_cancelling_from_python_leaves_nothing(native, shared_data, tmp_path):
    video = shared_data / "videos" / "sports2d_demo3_run_side.mp4"
    with pytest.raises(native.Cancelled):
        native.extract_silhouettes(video, tmp_path / "take", progress=lambda f, m: f < 0.3)
    assert list(tmp_path.iterdir()) == []


def test_a_damaged_take_is_reported_with_the_field(native, shared_data, tmp_path):
    native.extract_silhouettes(shared_data / "videos" / "sports2d_demo3_run_side.mp4", tmp_path / "take",
                               frames="0:10")
    manifest_path = tmp_path / "take" / "take.json"
    doc = json.loads(manifest_path.read_text())
    doc["fps"] = -1
    manifest_path.write_text(json.dumps(doc))
    problems = native.validate_take(tmp_path / "take")
    assert len(problems) == 1 and "'fps'" in problems[0] and "positive" in problems[0]
    with pytest.raises(native.FormatError):
        native.read_take(tmp_path / "take")


def test_user_mattes_are_imported(native, shared_data, tmp_path):
    """Mattes from a previous take come back unchanged through --mattes."""
    video = shared_data / "videos" / "sports2d_demo3_run_side.mp4"
    native.extract_silhouettes(video, tmp_path / "auto", frames="0:12")
    mattes = tmp_path / "mattes"
    mattes.mkdir()
    for i in range(12):
        shutil.copy(tmp_path / "auto" / "masks" / f"{i:06d}.png", mattes / f"matte_{i:04d}.png")
    report = native.extract_silhouettes(video, tmp_path / "imported", frames="0:12", mattes=str(mattes / "matte_%04d.png"))
    assert report["mode_used"] == "mattes"
    for i in (0, 6, 11):
        a = native.read_mask(tmp_path / "auto" / "masks" / f"{i:06d}.png")
        b = native.read_mask(tmp_path / "imported" / "masks" / f"{i:06d}.png")
        assert np.array_equal(a, b)


def test_progress_callbacks_that_return_nothing_go_on_and_false_cancels(native):
    standing = [{"root_position": [0.0, 0.95, 0.0], "root_rotation": [0.0, 0.0, 0.0], "joints": {}}] * 12
    fractions = []
    result = native.simulate_motion(None, standing, 30.0, {}, progress=lambda f, message: fractions.append(f))
    assert len(result["poses"]) == 12 and fractions and fractions[-1] == pytest.approx(1.0)
    with pytest.raises(native.Cancelled):
        native.simulate_motion(None, standing, 30.0, {}, progress=lambda f, message: False)


def _mask_iou(native, take, gt_dir, frames):
    manifest = native.read_take(take)
    ious = []
    for f in manifest["frames"]:
        if f["index"] in frames:
            a = native.read_mask(os.path.join(take, f["mask"])) > 0
            b = native.read_mask(os.path.join(gt_dir, "%06d.png" % f["index"])) > 0
            ious.append((a & b).sum() / max(1, (a | b).sum()))
    return float(np.mean(ious))


def test_quality_mode_outlines_the_person_better_than_fast_mode(native, walk_clip, tmp_path):
    """The segmenter on every frame, fused with the clean-plate subtraction, against the exact masks."""
    if not native.segmenter_model():
        pytest.skip("the optional segmenter model is not installed (tools/setup_isnet.py)")
    video, plate = os.path.join(walk_clip, "cam1.mp4"), os.path.join(walk_clip, "cam1_plate.png")
    masks = os.path.join(walk_clip, "masks", "cam1")
    fast = native.extract_silhouettes(video, tmp_path / "fast", frames="20:24", clean_plate=plate, mode="fast")
    quality = native.extract_silhouettes(video, tmp_path / "quality", frames="20:24", clean_plate=plate,
                                         mode="quality")
    assert fast["mode_used"] == "fast" and quality["mode_used"] == "quality"
    iou_fast = _mask_iou(native, tmp_path / "fast", masks, range(20, 24))
    iou_quality = _mask_iou(native, tmp_path / "quality", masks, range(20, 24))
    # Measured here: 0.82 fast, 0.92 quality (a person 130 px tall: every edge pixel counts).
    assert iou_quality > 0.9, (iou_fast, iou_quality)
    assert iou_quality > iou_fast + 0.05, (iou_fast, iou_quality)
    # Its outlines were checked by the keypoint network where that is installed (docs/silhouettes.md).
    assert quality["person_check"] == (native.keypoint_model() is not None)


def test_the_person_check_can_be_turned_off(repo_root, native, walk_clip, tmp_path):
    import subprocess
    import sys
    require(bool(native.segmenter_model()), "the optional segmenter model is not installed (tools/setup_isnet.py)")
    video, plate = os.path.join(walk_clip, "cam1.mp4"), os.path.join(walk_clip, "cam1_plate.png")
    result = subprocess.run([sys.executable, str(repo_root / "kagemusha"), "silhouettes", video, "-o", tmp_path / "t",
                             "--frames", "20:22", "--clean-plate", plate, "--mode", "quality", "--no-person-check",
                             "-q"], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["person_check"] is False and report["frames_corrected_by_person_network"] == 0
    stage = [s for s in native.read_take(tmp_path / "t")["stages"] if s["name"] == "silhouettes"][-1]
    assert stage["settings"]["person_check"] is False


def test_quality_mode_without_the_model_says_how_to_get_it(native, walk_clip, tmp_path):
    with pytest.raises(native.Error, match="model"):
        native.extract_silhouettes(os.path.join(walk_clip, "cam1.mp4"), tmp_path / "take", frames="0:4",
                                   mode="quality", segmenter_model=str(tmp_path / "missing.onnx"))
    assert not (tmp_path / "take").exists()


def test_part_ends_say_which_way_the_feet_hands_and_head_point(native):
    """model_part_ends gives each part's joint and bone end in the pose's frame: at rest the feet point
    forward (+z, the way the body faces) from the ankles, the hands hang down, the head rises from the
    neck; turning the body half round about the vertical turns the feet to -z; the ends agree with
    model_joints where the two meet (the left forearm's joint is the CMU LeftForeArm joint)."""
    shape = native.body_shape(1.70)
    rest = {"root_position": [0.0, 1.0, 3.0], "root_rotation": [0.0, 0.0, 0.0], "joints": {}}
    ends = {k: (np.asarray(j), np.asarray(e)) for k, (j, e) in native.model_part_ends(rest, shape).items()}
    assert len(ends) == 14
    foot = ends["left_foot"][1] - ends["left_foot"][0]
    assert foot[2] > 0.1 and foot[1] < 0
    hand = ends["right_hand"][1] - ends["right_hand"][0]
    assert hand[1] < -0.1 and abs(hand[0]) < 0.02
    head = ends["head"][1] - ends["head"][0]
    assert head[1] == pytest.approx(0.15 * 1.70, abs=0.01)
    names = native.cmu_joint_names()
    joints = np.asarray(native.model_joints(rest, shape))
    assert np.allclose(ends["left_forearm"][0], joints[names.index("LeftForeArm")], atol=1e-9)
    turned = dict(rest, root_rotation=[0.0, np.pi, 0.0])
    j, e = (np.asarray(x) for x in native.model_part_ends(turned, shape)["left_foot"])
    assert (e - j)[2] < -0.1


def _cam04_frame(shared_data, index):
    import cv2
    capture = cv2.VideoCapture(str(shared_data / "videos" / "pose2sim_single_cam04.mp4"))
    capture.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = capture.read()
    assert ok, "cannot read frame %d of pose2sim cam04" % index
    return frame


def _person_box(mask):
    import cv2
    return list(cv2.boundingRect(mask.astype(np.uint8)))


def test_the_person_network_gives_back_the_back_the_segmenter_misses(native, shared_data):
    """pose2sim cam04 seen from behind: ISNet (a salient-object network) leaves out the bare back and the head
    in frame 90, not in frame 70; the keypoint network's person segmentation, checked in (quality mode's
    person check), brings frame 90's mask up to frame 70's size, and adds little to a mask that was right
    (docs/silhouettes.md)."""
    require(bool(native.segmenter_model()), "the optional segmenter model is not installed (tools/setup_isnet.py)")
    require(native.keypoint_model() is not None, "the keypoint model is not installed (tools/setup_keypoints.py)")
    masks, checked, keypoints = {}, {}, {}
    for index in (70, 90):
        frame = _cam04_frame(shared_data, index)
        # Where the person is, as the quality mode knows it from the subtraction: here from the network
        # shown the whole frame.
        rough = native.person_segmentation(frame, [0, 0, frame.shape[1], frame.shape[0]])
        assert rough is not None and (rough > 0).sum() > 20000
        box = _person_box(rough > 0)
        masks[index] = native.segment_person(frame, box) >= 0.5
        logits = native.person_segmentation(frame, box)
        result = native.check_person(masks[index].astype(np.uint8) * 255, logits)
        checked[index] = result["mask"] > 0
        assert result["added_pixels"] == int((checked[index] & ~masks[index]).sum())
        keypoints[index] = native.detect_keypoints(frame, box)
    # Measured 2026-12-22: frame 90 54k -> 129k px, frame 70 125k -> 135k (the cap added).
    assert masks[90].sum() < 0.6 * masks[70].sum(), "ISNet no longer misses the back: find another frame"
    assert checked[90].sum() > 0.85 * checked[70].sum()
    assert checked[70].sum() < 1.15 * masks[70].sum()
    # The shoulders and the nose (the network's landmark head, not the segmentation the check used) lie in
    # the checked mask, not all of them in ISNet's.
    upper = [keypoints[90]["points"][native.keypoint_names().index(n)] for n in ("left_shoulder", "right_shoulder", "nose")]
    inside = lambda mask: [bool(mask[int(round(y)), int(round(x))]) for x, y, _ in upper]  # noqa: E731
    assert all(inside(checked[90])), inside(checked[90])
    assert not all(inside(masks[90])), inside(masks[90])
