"""Motion tracking through the whole pipeline on Blender ground truth.

A 60 fps walk (1 s, 480x270) rendered by bench/groundtruth goes through
`./kagemusha capture` (with the render's own masks), and the exported joints
are compared with the truth. Also: the errors a user meets, the background
job the Blender operator uses, and the operator itself inside Blender.
"""
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "addon"))
from kagemusha.core import double, evaluation, export, jobs  # noqa: E402

CLIP = os.path.join(REPO, "build", "test_cache", "track_walk_60fps")  # the conftest's walk_clip
KAGEMUSHA = [sys.executable, os.path.join(REPO, "kagemusha")]


def run(*args, timeout=600):
    return subprocess.run(KAGEMUSHA + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def clip(walk_clip):
    return walk_clip


@pytest.fixture(scope="module")
def captured(captured_walk):
    return captured_walk


def mpjpe_by_frame(native, manifest, clip_dir):
    """{frame index: MPJPE mm} over the frames with a pose."""
    truth = json.load(open(os.path.join(clip_dir, "joints3d.json")))
    doc = export.joints_document(native, manifest)
    errors = {}
    for index, joints in zip(doc["frame_indices"], doc["frames"]):
        if joints is not None:
            t = evaluation.select_joints(truth["frames"][index], truth["joints"], doc["joints"])
            errors[index] = evaluation.aligned_joint_errors(np.array(joints), t).mean() * 1000
    return errors


def mpjpe_per_frame(native, manifest, clip_dir):
    return np.array(list(mpjpe_by_frame(native, manifest, clip_dir).values()))


def test_capture_tracks_every_frame_and_reports_it(native, captured, clip):
    take, summary = captured
    manifest = native.read_take(take)
    assert native.validate_take(take) == []
    # The keypoint stage runs where its model is installed (the README's set-up installs it).
    stages = ["silhouettes"] + (["keypoints"] if native.keypoint_model() else []) + ["initial_pose", "tracking",
                                                                                     "texture"]
    assert [s["name"] for s in manifest["stages"]] == stages
    posed = [f for f in manifest["frames"] if f.get("pose")]
    assert len(posed) == len(manifest["frames"]) == 60
    assert all(f["pose"]["source"] == "flow" and 0.0 <= f["pose"]["confidence"] <= 1.0 for f in posed)
    assert all("initial" in f["pose"] for f in posed)  # the initial pose is kept beside the tracked one
    tracking = summary["tracking"]
    assert tracking["tracked_frames"] == 60 and tracking["anchor_frame"] is not None
    assert set(summary["stage_seconds"]) == set(stages)
    assert manifest["body_model"]["widths_source"] == "tracking"


def test_tracked_joints_follow_the_ground_truth(native, captured, clip):
    take, _ = captured
    tracked = mpjpe_per_frame(native, native.read_take(take), clip)
    # Measured here: median about 80-100 mm on this walk (bench/track has the full figures).
    assert np.median(tracked) < 160, np.median(tracked)
    assert np.percentile(tracked, 90) < 300


def test_export_writes_the_ground_truth_layout(native, captured, tmp_path):
    take, _ = captured
    out = tmp_path / "joints.json"
    result = run("export", take, "--joints", str(out))
    assert result.returncode == 0, result.stderr
    doc = json.loads(out.read_text())
    assert doc["joints"] == list(native.cmu_joint_names()) and len(doc["joints"]) == 14
    assert doc["frame"] == "calibration_world" and doc["units"] == "m"
    assert len(doc["frames"]) == 60 and all(len(f) == 14 for f in doc["frames"])
    # In the calibration's world the feet are near the floor (z = 0), the head above them.
    frames = np.array(doc["frames"])
    head, feet = frames[:, 0, 2], frames[:, [10, 13], 2].min(axis=1)
    assert np.all(head - feet > 1.0) and np.median(np.abs(feet)) < 0.3


def test_tracking_without_recovery_or_silhouette_still_runs(native, captured, tmp_path):
    take, _ = captured
    report = native.track_take(take, output=str(tmp_path / "plain"), recovery=False,
                               settings={"use_silhouette": False})
    assert report["frames"] == 60 and report["reinitialised_frames"] == []


def _captured_anchor(take):
    """The frame the capture's tracking started from (flag track_anchor); tracking the same initial
    poses again starts there too."""
    manifest = json.load(open(os.path.join(take, "take.json")))
    return next(f["index"] for f in manifest["frames"] if "track_anchor" in f["quality"]["flags"])


def _with_blank_frames(take, target, indices, flag):
    """A copy of `take` whose frames `indices` have empty masks, flagged like the silhouette
    stage flags them (`sudden_change`, or `no_person` alone)."""
    import cv2
    shutil.copytree(take, target)
    manifest_path = os.path.join(target, "take.json")
    manifest = json.load(open(manifest_path))
    for f in manifest["frames"]:
        if f["index"] in indices:
            mask = cv2.imread(os.path.join(target, f["mask"]), cv2.IMREAD_GRAYSCALE)
            cv2.imwrite(os.path.join(target, f["mask"]), np.zeros_like(mask))
            f["quality"]["person_found"] = False
            f["quality"]["mask_area"] = 0.0
            f["quality"]["flags"] = sorted(set(f["quality"]["flags"]) | {"no_person", flag})
    json.dump(manifest, open(manifest_path, "w"), indent=1)
    return target


def test_tracking_carries_the_pose_over_sudden_changes(native, captured, tmp_path):
    """Frames the silhouette stage refused as a sudden change of the whole scene are carried
    over; the same frames simply without a person end the track (no recovery here)."""
    take, _ = captured
    anchor = _captured_anchor(take)
    blank = [anchor + 10, anchor + 11] if anchor + 12 < 60 else [anchor - 11, anchor - 10]
    flagged = _with_blank_frames(take, str(tmp_path / "sudden"), blank, "sudden_change")
    report = native.track_take(flagged, output=str(tmp_path / "sudden_tracked"), recovery=False)
    assert report["lost_frames"] == [], report["lost_frames"]
    tracked = {f["index"]: f for f in native.read_take(str(tmp_path / "sudden_tracked"))["frames"]}
    assert all(tracked[i]["pose"] is not None for i in blank)
    unflagged = _with_blank_frames(take, str(tmp_path / "gone"), blank, "no_person")
    report = native.track_take(unflagged, output=str(tmp_path / "gone_tracked"), recovery=False)
    assert set(blank) <= set(report["lost_frames"]), report["lost_frames"]


def test_a_lost_track_restarts_on_an_unconfident_pose_that_fits(native, captured, clip, tmp_path):
    """Clips the database covers poorly have few confident initial poses; a lost track then
    restarts on any frame's initial pose that fits the silhouette (IoU >= lost_iou and better
    than the lost track), instead of staying lost to the end. Here: only the anchor is left
    confident and the person is gone for two frames."""
    take, _ = captured
    anchor = native.track_take(take, output=str(tmp_path / "plain"), recovery=False)["anchor_frame"]
    blank = [anchor + 10, anchor + 11] if anchor + 25 < 60 else [anchor - 25, anchor - 24]
    gone = _with_blank_frames(take, str(tmp_path / "gone"), blank, "no_person")
    manifest_path = os.path.join(gone, "take.json")
    manifest = json.load(open(manifest_path))
    for f in manifest["frames"]:
        if f["index"] != anchor:
            f["quality"]["flags"] = [x for x in f["quality"]["flags"] if x != "init_confident"]
    json.dump(manifest, open(manifest_path, "w"), indent=1)
    stuck = native.track_take(gone, output=str(tmp_path / "stuck"), recovery=False)
    report = native.track_take(gone, output=str(tmp_path / "recovered"))
    beyond = [i for i in stuck["lost_frames"] if i not in blank]
    assert len(beyond) >= 10, stuck["lost_frames"]  # without recovery it stays lost past the gap
    assert report["reinitialised_frames"], report
    assert set(report["lost_frames"]) < set(stuck["lost_frames"]), (report["lost_frames"], stuck["lost_frames"])
    assert len(report["lost_frames"]) <= len(blank) + 3, report["lost_frames"]
    # The restarted frames follow the person as well as the plain track does there.
    errors = mpjpe_by_frame(native, native.read_take(str(tmp_path / "recovered")), clip)
    plain = mpjpe_by_frame(native, native.read_take(str(tmp_path / "plain")), clip)
    after = [i for i in errors if i in plain and (i > max(blank) if blank[0] > anchor else i < min(blank))]
    assert len(after) >= 10
    assert np.median([errors[i] for i in after]) < np.median([plain[i] for i in after]) + 60, (
        np.median([errors[i] for i in after]), np.median([plain[i] for i in after]))


def _turned_round_anchor(native, take, target):
    """A copy of `take` whose anchor is hand-set to its initial pose turned round (180 degrees
    about the world's up, z in the calibration), so tracking starts facing away from the truth."""
    import cv2
    anchor = _captured_anchor(take)
    shutil.copytree(take, target)
    manifest_path = os.path.join(target, "take.json")
    manifest = json.load(open(manifest_path))
    frame = next(f for f in manifest["frames"] if f["index"] == anchor)
    initial = frame["pose"].get("initial", frame["pose"])  # a tracked take keeps it under "initial"
    rotation, _ = cv2.Rodrigues(np.asarray(initial["root_rotation"], float))
    initial["root_rotation"] = cv2.Rodrigues(np.diag([-1.0, -1.0, 1.0]) @ rotation)[0].ravel().tolist()
    initial.pop("keypoint_pose", None)
    frame["quality"]["flags"] = sorted(set(frame["quality"]["flags"]) | {"init_manual"})
    json.dump(manifest, open(manifest_path, "w"), indent=1)
    return anchor


def test_keypoints_outvote_a_track_turned_round(native, captured, clip, tmp_path):
    """A body turned round fits the silhouette as well and passes the detections' gate, and the
    detections' soft pull cannot turn it back; the frames' keypoints, which know left from right,
    restart it on the initial pose they side with (keypoint_outvote)."""
    take, _ = captured
    turned = str(tmp_path / "turned")
    anchor = _turned_round_anchor(native, take, turned)
    results = {}
    for frames in (0, 3):
        out = str(tmp_path / ("tracked_%d" % frames))
        report = native.track_take(turned, output=out, keypoint_outvote=frames, fit_surface=False,
                                   fit_frame_surfaces=False)
        assert report["anchor_frame"] == anchor
        errors = mpjpe_by_frame(native, native.read_take(out), clip)
        away = [errors[i] for i in errors if abs(i - anchor) >= 10]
        assert len(away) >= 20
        results[frames] = (report["reinitialised_frames"], float(np.median(away)))
    assert results[0][0] == [] and results[0][1] > 180, results  # it stays turned round without
    near = [i for i in results[3][0] if abs(i - anchor) <= 6]
    assert near, results  # restarted within a few frames of the anchor
    assert results[3][1] < 110 and results[3][1] < results[0][1] - 80, results


def test_the_track_passes_through_frames_posed_by_hand(native, captured, clip, tmp_path):
    """A frame posed by hand other than the anchor is a key: the track is bent to pass through it
    exactly (the key's correction fades out over its reach to either side, so no jump), nearby
    frames take the better pose, and frames beyond its reach keep the track as it was (on the far
    side of the anchor). Here frame 30 is set by hand to its own initial pose (so it is the anchor
    in both runs) and the key, frame 42, to the body model fitted to the ground truth's joints."""
    take, _ = captured
    manifest = native.read_take(take)
    first, key, reach_s = 30, 42, 0.25  # the anchor (set by hand to its own initial pose), the key, its reach
    truth = json.load(open(os.path.join(clip, "joints3d.json")))
    names = native.cmu_joint_names()
    true_joints = evaluation.select_joints(truth["frames"][key], truth["joints"], names)
    fitted = native.fit_pose_to_joints([np.asarray(j) for j in true_joints], shape=manifest["body_model"])["pose"]
    runs = {}
    for with_key in (False, True):
        source = str(tmp_path / ("keyed" if with_key else "plain"))
        shutil.copytree(take, source)
        start = next(f for f in manifest["frames"] if f["index"] == first)["pose"]
        native.set_take_frame_pose(source, first, start.get("initial", start))  # the anchor, by hand in both
        if with_key:
            native.set_take_frame_pose(source, key, fitted)
        # The width fit off: it learns from every frame, the key's too, and would move the far ones a little.
        report = native.track_take(source, output=source + "_tracked", refine_widths=False, fit_surface=False,
                                   fit_frame_surfaces=False, key_reach=reach_s)
        tracked = native.read_take(source + "_tracked")
        joints = {f["index"]: np.asarray(native.model_joints(f["pose"], tracked["body_model"]))
                  for f in tracked["frames"] if f.get("pose")}
        runs[with_key] = (report, tracked, joints, mpjpe_by_frame(native, tracked, clip))
    plain, keyed = runs[False], runs[True]
    assert plain[0]["anchor_frame"] == keyed[0]["anchor_frame"] == first
    assert plain[0]["key_frames"] == [] and keyed[0]["key_frames"] == [key]
    frame = next(f for f in keyed[1]["frames"] if f["index"] == key)
    assert "track_key" in frame["quality"]["flags"]
    assert {(first, "anchor"), (key, "key")} <= set(double.tracking_markers(keyed[1]))  # Blender's timeline
    info = run("info", str(tmp_path / "keyed_tracked"))
    assert info.returncode == 0 and json.loads(info.stdout)["tracking"]["key_frames"] == [key]
    refused = run("track", str(tmp_path / "keyed"), "-o", str(tmp_path / "refused"), "--key-reach", "0", "-q")
    assert refused.returncode == 2 and "key reach" in refused.stderr and not (tmp_path / "refused").exists()
    set_joints = np.asarray(native.model_joints(fitted, keyed[1]["body_model"]))
    assert np.abs(keyed[2][key] - set_joints).max() < 1e-3  # exactly where it was set
    near = [i for i in range(key - 5, key + 6) if i in keyed[3]]
    assert keyed[3][key] < 30 and np.mean([keyed[3][i] for i in near]) < np.mean([plain[3][i] for i in near]) - 10, (
        keyed[3][key], [round(keyed[3][i]) for i in near], [round(plain[3][i]) for i in near])

    def steps(joints, frames):  # the largest joint move between consecutive frames, mm
        return [1000 * np.linalg.norm(joints[i] - joints[i - 1], axis=1).max() for i in frames
                if i in joints and i - 1 in joints]
    around = range(key - 3, key + 4)
    assert max(steps(keyed[2], around)) <= max(steps(plain[2], around)) + 10  # no jump onto the key
    reach = int(round(reach_s * manifest["fps"]))
    untouched = [i for i in plain[2] if abs(i - key) > reach and abs(i - first) > reach and (i - first) * (key - first) < 0]
    assert untouched and all(np.abs(keyed[2][i] - plain[2][i]).max() < 1e-4 for i in untouched)


def test_capture_errors_are_clear_and_leave_nothing(native, tmp_path):
    out = tmp_path / "take"
    result = run("capture", str(tmp_path / "missing.mp4"), "-o", str(out), "-q")
    assert result.returncode == 2
    assert "missing.mp4" in result.stderr
    assert not out.exists() and os.listdir(tmp_path) == []  # no take, no staging folder
    bogus = tmp_path / "notavideo.mp4"
    bogus.write_text("not a video")
    result = run("capture", str(bogus), "-o", str(out), "-q")
    assert result.returncode == 2 and "notavideo.mp4" in result.stderr
    assert sorted(os.listdir(tmp_path)) == ["notavideo.mp4"]


def test_tracking_needs_an_initial_pose(native, clip, tmp_path):
    take = str(tmp_path / "masks_only")
    native.extract_silhouettes(os.path.join(clip, "cam1.mp4"), take, mattes=os.path.join(clip, "masks", "cam1"))
    with pytest.raises(native.Error, match="init"):
        native.track_take(take)
    result = run("export", take, "--joints", str(tmp_path / "j.json"))
    assert result.returncode == 2 and "no posed frames" in result.stderr
    assert not (tmp_path / "j.json").exists()


def test_background_job_leaves_the_main_thread_free(native, captured, tmp_path):
    take, _ = captured
    job = jobs.BackgroundJob(lambda progress: native.track_take(take, output=str(tmp_path / "bg"),
                                                                progress=progress)).start()
    ticks, fractions = 0, []
    while not job.done:
        ticks += 1
        fractions.append(job.progress[0])
        time.sleep(0.005)
    assert job.error is None, job.error
    assert job.result["frames"] == 60
    assert ticks > 10  # the main thread kept running while the job worked
    assert fractions == sorted(fractions) and fractions[-1] > 0.5


def test_background_job_cancels_without_writing(native, captured, tmp_path):
    take, _ = captured
    job = jobs.BackgroundJob(lambda progress: native.track_take(take, output=str(tmp_path / "cancelled"),
                                                                progress=progress))
    job.cancel()
    job.start().wait(120)
    assert isinstance(job.error, native.Error) and "cancel" in str(job.error)
    assert not (tmp_path / "cancelled").exists()


def test_capture_operator_in_blender(native, clip, blender_binary, tmp_path):
    take = str(tmp_path / "from_blender")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "scripts")
    env["BLENDER_USER_CONFIG"] = str(tmp_path / "config")
    script = os.path.join(REPO, "tests", "blender", "capture_operator.py")
    result = subprocess.run([blender_binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python", script,
                             "--", os.path.join(clip, "cam1.mp4"), take, "0:30"],
                            capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0 and "CAPTURE OK" in result.stdout, (result.stdout + result.stderr)[-4000:]
    manifest = native.read_take(take)
    assert len(manifest["frames"]) == 30 and [s["name"] for s in manifest["stages"]][-2:] == ["tracking", "texture"]


def test_import_take_as_double_in_blender(native, captured, blender_binary, tmp_path):
    take, summary = captured
    manifest = native.read_take(take)
    assert manifest["body_model"]["mesh"]["vertices"] > 5000  # the tracking stage stored the body mesh
    frame = manifest["frames"][30]["index"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "scripts")
    env["BLENDER_USER_CONFIG"] = str(tmp_path / "config")
    script = os.path.join(REPO, "tests", "blender", "import_double.py")
    result = subprocess.run([blender_binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python", script,
                             "--", take, str(frame)], capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0 and "IMPORT OK" in result.stdout, (result.stdout + result.stderr)[-4000:]


def test_texture_holds_the_persons_colours(native, captured, clip):
    import cv2

    take, _ = captured
    manifest = native.read_take(take)
    texture = manifest["body_model"]["texture"]
    atlas = cv2.imread(os.path.join(take, texture["png"]))
    confidence = cv2.imread(os.path.join(take, texture["confidence"]), cv2.IMREAD_GRAYSCALE)
    assert atlas.shape == (1024, 1024, 3) and os.path.getsize(os.path.join(take, texture["exr"])) > 100000
    seen = confidence > 0
    # One side of a walk seen from the side: 0.21 of the atlas here (0.20-0.24 over re-renders of the
    # clip; 0.03 less since each frame's surface follows the mattes closely, its rim no longer past them).
    assert 0.15 < seen.mean() < 0.9
    # The colours gathered are the person's: their mean is the mean of the masked pixels of the video.
    video = cv2.VideoCapture(os.path.join(clip, "cam1.mp4"))
    person = []
    for index in range(0, 60, 10):
        video.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = video.read()
        mask = native.read_mask(os.path.join(take, "masks", "%06d.png" % index)) > 0
        person.append(frame[mask])
    person = np.concatenate(person).mean(axis=0)
    gathered = atlas[seen].mean(axis=0)
    assert np.all(np.abs(gathered - person) < 30), (gathered, person)


def _texture_error_at(native, take, manifest, frame, atlas, camera, video):
    """Mean colour difference (0..255) between an atlas and frame `frame` of the video at the mesh's
    vertices that face the camera there and fall inside the person's mask."""
    import cv2

    record = next(f for f in manifest["frames"] if f["index"] == frame)
    mesh_file = os.path.join(take, manifest["body_model"]["mesh"]["file"])
    mesh = native.read_body_mesh(mesh_file)
    world, normals = native.pose_body_mesh(mesh_file, manifest["body_model"], record["pose"])
    R, t = np.array(camera.R), np.array(camera.t).ravel()
    cam, facing_n = world @ R.T + t, normals @ R.T
    pixels = np.array([camera.project(p) for p in world])
    facing = np.einsum("ij,ij->i", facing_n, -cam / np.linalg.norm(cam, axis=1, keepdims=True)) > 0.5
    video.set(cv2.CAP_PROP_POS_FRAMES, frame)
    ok, image = video.read()
    mask = native.read_mask(os.path.join(take, record["mask"])) > 0
    h, w = mask.shape
    uv = np.zeros((len(world), 2))
    uv[mesh["triangles"].ravel()] = np.asarray(mesh["corner_uv"]).reshape(-1, 2)
    px = np.round(pixels).astype(int)
    inside = facing & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    inside[inside] &= mask[px[inside, 1], px[inside, 0]]
    n = atlas.shape[0]
    tx = np.clip((uv[inside, 0] * n).astype(int), 0, n - 1)
    ty = np.clip(((1 - uv[inside, 1]) * n).astype(int), 0, n - 1)
    real = image[px[inside, 1], px[inside, 0]].astype(float)
    return float(np.abs(atlas[ty, tx].astype(float) - real).mean()), int(inside.sum())


def test_per_frame_textures_hold_the_moment(native, captured, clip, tmp_path):
    """Frames left out of the texture: their per-frame textures, gathered from the frames around them,
    match them better than the whole clip's atlas does; every frame of the range has one."""
    import cv2

    take, _ = captured
    held_take = str(tmp_path / "held")
    report = native.texture_take(take, output=held_take, hold_out_every=10)
    manifest = native.read_take(held_take)
    frames = manifest["body_model"]["texture"]["frames"]
    assert report["frame_textures"] == frames["last"] - frames["first"] + 1 >= 50
    for index in range(frames["first"], frames["last"] + 1):
        assert os.path.isfile(os.path.join(held_take, frames["pattern"] % index)), index
    camera = {c.name: c for c in native.read_calibration(os.path.join(clip, "calibration.json"))}["cam1"]
    video = cv2.VideoCapture(os.path.join(clip, "cam1.mp4"))
    clip_atlas = cv2.resize(cv2.imread(os.path.join(held_take, "texture.png")), (frames["size"],) * 2,
                            interpolation=cv2.INTER_AREA)
    tracked = [f["index"] for f in manifest["frames"] if f.get("pose") and f["pose"]["source"] == "flow"]
    moment, whole = [], []
    for frame in tracked[::10]:  # the held-out frames
        atlas = cv2.imread(os.path.join(held_take, frames["pattern"] % frame))
        error, count = _texture_error_at(native, held_take, manifest, frame, atlas, camera, video)
        assert count > 300
        moment.append(error)
        whole.append(_texture_error_at(native, held_take, manifest, frame, clip_atlas, camera, video)[0])
    assert np.mean(moment) < 0.9 * np.mean(whole), (moment, whole)
    # What the importer shows: the sequence while every file is there and the frames follow the video.
    assert double.frame_textures(held_take, manifest)["first"] == frames["first"]
    mocap = dict(manifest, source=dict(manifest["source"], codec="bvh"))
    assert double.frame_textures(held_take, mocap) is None
    os.remove(os.path.join(held_take, frames["pattern"] % frames["last"]))
    assert double.frame_textures(held_take, manifest) is None


def _mesh_iou(native, take, manifest, camera):
    """Mean IoU of the take's posed body mesh against its masks, over the posed frames."""
    shape, mesh = manifest["body_model"], os.path.join(take, "body_mesh.kgmesh")
    scores = []
    for f in manifest["frames"]:
        if f.get("pose") and f["mask"]:
            model = native.render_mesh_mask(mesh, shape, f["pose"], camera) > 0
            person = native.read_mask(os.path.join(take, f["mask"])) > 0
            scores.append((model & person).sum() / max((model | person).sum(), 1))
    return float(np.mean(scores)), len(scores)


def test_the_doubles_surface_takes_the_persons_outline(native, captured, clip, tmp_path):
    """The body mesh fitted to the masks (the default) outlines the person better than the part solids' mesh,
    over every tracked frame of the walk, not only the 40 it was fitted to; its rig and atlas stay."""
    take, _ = captured
    assert native.read_take(take)["body_model"]["mesh"]["surface_fit"]["frames"] == 40  # capture fits it
    # The same tracking with and without the fit (each run refines the widths afresh from the take's).
    fitted_take, plain_take = str(tmp_path / "fitted"), str(tmp_path / "plain")
    native.track_take(take, output=fitted_take)
    native.track_take(take, output=plain_take, fit_surface=False)
    fitted, plain = native.read_take(fitted_take), native.read_take(plain_take)
    record = fitted["body_model"]["mesh"]["surface_fit"]
    assert record["iou_after"] > record["iou_before"] + 0.01, record
    assert 0 < record["max_offset_mm"] <= 100.0 + 1e-3
    assert "surface_fit" not in plain["body_model"]["mesh"]
    camera = {c.name: c for c in native.read_calibration(os.path.join(clip, "calibration.json"))}["cam1"]
    fitted_iou, frames = _mesh_iou(native, fitted_take, fitted, camera)
    plain_iou, _ = _mesh_iou(native, plain_take, plain, camera)
    assert frames >= 50
    assert fitted_iou > plain_iou + 0.025, (fitted_iou, plain_iou)
    a = native.read_body_mesh(os.path.join(fitted_take, "body_mesh.kgmesh"))
    b = native.read_body_mesh(os.path.join(plain_take, "body_mesh.kgmesh"))
    assert np.array_equal(a["triangles"], b["triangles"]) and np.array_equal(a["corner_uv"], b["corner_uv"])
    moved = np.linalg.norm(a["positions"] - b["positions"], axis=1)
    assert 0.002 < moved.mean() < 0.05 and moved.max() <= 0.1 + 1e-4, (moved.mean(), moved.max())


def _own_surface_outline_misses(native, take, camera, every=5):
    """Share of the pixels within 2 px of each mask's outline where the frame's own surface disagrees
    with the mask, every `every`th tracked frame; and the take's frame-surface record."""
    import cv2

    manifest = native.read_take(take)
    record = manifest["body_model"]["mesh"]["frame_surfaces"]
    first, offsets = native.read_frame_surfaces(os.path.join(take, record["file"]))
    mesh, shape = os.path.join(take, "body_mesh.kgmesh"), manifest["body_model"]
    missed = ring_pixels = 0
    for f in [f for f in manifest["frames"] if f.get("pose") and f["pose"]["source"] == "flow"][::every]:
        person = (native.read_mask(os.path.join(take, f["mask"])) > 0).astype(np.uint8)
        model = native.render_mesh_mask(mesh, shape, f["pose"], camera, offsets=offsets[f["index"] - first]) > 0
        square = np.ones((5, 5), np.uint8)
        ring = (cv2.dilate(person, square) - cv2.erode(person, square)) > 0
        missed += int((ring & (model != (person > 0))).sum())
        ring_pixels += int(ring.sum())
    return missed / max(ring_pixels, 1), record


def test_surfaces_follow_the_users_mattes_closely(native, captured, clip, tmp_path):
    """The test walk's masks are its exact mattes (capture --mattes), so each frame's surface follows its
    matte closely - within 8 cm, smoothed over one frame - and misses the person's outline less often
    than with the settings for the silhouette stage's own masks (4.5 cm, smoothed over 2 frames)."""
    take, _ = captured
    camera = {c.name: c for c in native.read_calibration(os.path.join(clip, "calibration.json"))}["cam1"]
    # Both tracked again from the same take, so they differ in their surfaces alone.
    close_take, loose_take = str(tmp_path / "close"), str(tmp_path / "loose")
    native.track_take(take, output=close_take)
    native.track_take(take, output=loose_take, frame_surface={"masks": "computed"})
    close_misses, close = _own_surface_outline_misses(native, close_take, camera)
    loose_misses, looser = _own_surface_outline_misses(native, loose_take, camera)
    assert close["bound_mm"] == pytest.approx(80) and close["temporal_sigma_frames"] == 1, close
    assert looser["bound_mm"] == pytest.approx(45) and looser["temporal_sigma_frames"] > 1, looser
    assert close_misses < 0.9 * loose_misses, (close_misses, loose_misses)  # here 0.095 against 0.116
    stages = native.read_take(close_take)["stages"]
    assert [s for s in stages if s["name"] == "tracking"][-1]["settings"]["frame_surface_rim_facing"] == 0.8
    with pytest.raises(ValueError, match="'computed' or 'mattes'"):
        native.track_take(take, output=str(tmp_path / "bad"), frame_surface={"masks": "exact"})


def test_every_frame_has_its_own_surface(native, captured, clip, tmp_path):
    """Capture gives every tracked frame its own surface (the clip's, fitted again to that frame's mask
    within a few centimetres): it outlines the person better than the clip's one surface on every tenth
    frame, and the point cache Blender plays is that surface, frame for frame."""
    take, _ = captured
    manifest = native.read_take(take)
    record = manifest["body_model"]["mesh"]["frame_surfaces"]
    tracked = [f for f in manifest["frames"] if f.get("pose") and f["pose"]["source"] == "flow"]
    assert record["fitted_frames"] >= len(tracked) - 2 and record["iou_after"] > record["iou_before"] + 0.03, record
    assert 0 < record["max_offset_mm"] <= record["bound_mm"] * 1.01 and record["bound_mm"] <= 80
    first, offsets = native.read_frame_surfaces(os.path.join(take, record["file"]))
    assert first == record["first"] and len(offsets) == record["last"] - first + 1
    camera = {c.name: c for c in native.read_calibration(os.path.join(clip, "calibration.json"))}["cam1"]
    mesh, shape = os.path.join(take, "body_mesh.kgmesh"), manifest["body_model"]
    clip_iou, own_iou = [], []
    for f in tracked[::10]:
        person = native.read_mask(os.path.join(take, f["mask"])) > 0
        for scores, moved in ((clip_iou, None), (own_iou, offsets[f["index"] - first])):
            model = native.render_mesh_mask(mesh, shape, f["pose"], camera, offsets=moved) > 0
            scores.append((model & person).sum() / max((model | person).sum(), 1))
    assert np.mean(own_iou) > np.mean(clip_iou) + 0.03, (clip_iou, own_iou)
    assert min(np.array(own_iou) - np.array(clip_iou)) > -0.01

    # Blender's point cache: cache frame k is source frame first + k's rest mesh with its own surface.
    copy = str(tmp_path / "take")
    shutil.copytree(take, copy, ignore=shutil.ignore_patterns("blender_cache", "texture_frames"))
    rest, _, _ = double.rest_mesh(native, copy, manifest)
    path, cache_first = double.surface_cache(native, copy, manifest, rest)
    assert cache_first == first and path.startswith(copy)
    frames = np.memmap(path, "<f4", "r", offset=32).reshape(len(offsets), len(rest), 3)
    k = len(offsets) // 2
    moved, _ = native.pose_body_mesh(mesh, shape, double.ZERO_POSE, offsets=offsets[k])
    from kagemusha.core import rig
    assert np.abs(frames[k] - moved @ rig.REST.T).max() < 1e-5
    stamp = os.path.getmtime(path)
    assert double.surface_cache(native, copy, manifest, rest)[0] == path and os.path.getmtime(path) == stamp
    # A damaged surface file is a clear error, not a wrong double.
    surfaces = os.path.join(copy, record["file"])
    with open(surfaces, "r+b") as f:
        f.truncate(os.path.getsize(surfaces) - 7)
    with pytest.raises(native.Error, match="truncated or foreign"):
        double.surface_cache(native, copy, manifest, rest)
    # Off: no file, no record (and a re-track removes an earlier run's file and Blender's cache).
    assert os.path.isdir(os.path.join(copy, "blender_cache"))
    native.track_take(copy, fit_frame_surfaces=False)
    assert "frame_surfaces" not in native.read_take(copy)["body_model"]["mesh"]
    assert not os.path.exists(surfaces) and not os.path.exists(os.path.join(copy, "blender_cache"))


def test_render_from_a_new_viewpoint_and_the_source_plate(native, captured, tmp_path):
    import cv2

    take, _ = captured
    orbit = tmp_path / "orbit.mp4"
    result = run("render", take, "-o", str(orbit), "--orbit", "90", "--elevation", "10", "--engine", "workbench",
                 "--scale", "0.5", "--frames", "10:15", "-q")
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads(result.stdout)["frame_textures"] is False  # a new viewpoint: the clip's atlas
    video = cv2.VideoCapture(str(orbit))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 5 and int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 240
    ok, frame = video.read()
    assert ok and (np.abs(frame.astype(int) - 128).sum(axis=2) > 40).mean() > 0.01  # the person over the grey
    # From the source camera over the plate, the double covers the person's mask.
    plate = tmp_path / "plate.mp4"
    result = run("render", take, "-o", str(plate), "--background", "plate", "--engine", "workbench",
                 "--frames", "20:22", "-q")
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads(result.stdout)["frame_textures"] is True  # the source view: each moment's own texture
    # A new viewpoint cannot see the plate: a clear refusal, nothing written.
    refused = tmp_path / "refused.mp4"
    result = run("render", take, "-o", str(refused), "--orbit", "45", "--background", "plate", "-q")
    assert result.returncode == 2 and "only seen from the source camera" in result.stderr
    assert not refused.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["orbit.mp4", "plate.mp4"]


def test_render_writes_lossless_frames_into_a_folder(native, captured, tmp_path):
    """`-o FOLDER/`: one PNG per frame named by its source frame, the same picture as the video without
    the codec's loss; a folder with files in it or an unknown video type is refused before Blender runs,
    and nothing half-written is left beside the output."""
    import cv2

    take, _ = captured
    common = ("--background", "plate", "--engine", "workbench", "--frames", "20:22", "-q")
    folder = tmp_path / "frames"
    result = run("render", take, "-o", str(folder) + os.sep, *common)
    assert result.returncode == 0, result.stderr[-3000:]
    assert sorted(p.name for p in folder.iterdir()) == ["000020.png", "000021.png"]
    video = tmp_path / "frames.mp4"
    assert run("render", take, "-o", str(video), *common).returncode == 0
    ok, encoded = cv2.VideoCapture(str(video)).read()
    lossless = cv2.imread(str(folder / "000020.png"))
    assert ok and lossless.shape == encoded.shape
    mse = ((lossless.astype(float) - encoded.astype(float)) ** 2).mean()
    assert 10 * np.log10(255 ** 2 / mse) > 28  # the same frame; the video only adds its codec's loss
    # Over the plate, the PNG is the source frame itself away from the person (lossless), and the
    # double drawn where the person is.
    manifest = native.read_take(take)
    reader = native.VideoReader(manifest["source"]["path"])
    reader.seek(20)
    source = reader.read().astype(float)
    person = native.read_mask(os.path.join(take, next(f["mask"] for f in manifest["frames"] if f["index"] == 20))) > 0
    away = ~(cv2.dilate(person.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0)
    difference = np.abs(lossless.astype(float) - source).mean(axis=2)
    assert difference[away].mean() < 1.0 and difference[person].mean() > 3 * max(difference[away].mean(), 0.3)
    # Refusals: a folder with files in it (left as it was), a video type the writer does not make.
    result = run("render", take, "-o", str(folder) + os.sep, *common)
    assert result.returncode == 2 and "folder with files in it" in result.stderr
    assert sorted(p.name for p in folder.iterdir()) == ["000020.png", "000021.png"]
    result = run("render", take, "-o", str(tmp_path / "frames.avi"), *common)
    assert result.returncode == 2 and "write an .mp4 video" in result.stderr
    result = run("render", take, "-o", str(tmp_path / "bad") + os.sep, "--frames", "22:20", "-q")
    assert result.returncode == 2 and "A:B:STEP" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "frames.mp4"]
    # Every STEP-th frame of a range, counted from its first.
    stepped = tmp_path / "stepped"
    result = run("render", take, "-o", str(stepped) + os.sep, "--background", "color", "--engine", "workbench",
                 "--frames", "20:31:5", "-q")
    assert result.returncode == 0, result.stderr[-3000:]
    assert sorted(p.name for p in stepped.iterdir()) == ["000020.png", "000025.png", "000030.png"]


def test_render_keeps_the_persons_alpha_for_compositing_elsewhere(native, captured, tmp_path):
    """`--background none` writes the person alone, a PNG per frame with its alpha, for a compositor: empty
    away from the person, solid inside her, and laid over the source frame it is the `--background plate`
    render to a grey level - through a pinhole and through a bent lens alike. A video cannot hold the
    alpha: refused before Blender runs, nothing written."""
    import cv2

    from kagemusha.core import render

    take, _ = captured
    frame = 20
    manifest = native.read_take(take)
    reader = native.VideoReader(manifest["source"]["path"])
    reader.seek(frame)
    source = reader.read()
    person = native.read_mask(os.path.join(take, manifest["frames"][frame]["mask"])) > 0
    away = ~(cv2.dilate(person.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0)
    inside = cv2.erode(person.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    lens = tmp_path / "lens"
    shutil.copytree(take, lens)
    bent = json.load(open(lens / "take.json"))
    bent["camera"]["dist"] = [-0.3, 0.1, 0.001, -0.001, 0.0]
    json.dump(bent, open(lens / "take.json", "w"))
    for name, folder in (("pinhole", take), ("lens", str(lens))):
        outputs = {}
        for background in ("none", "plate"):
            out = tmp_path / ("%s_%s" % (name, background))
            result = run("render", folder, "-o", str(out) + os.sep, "--background", background, "--engine",
                         "workbench", "--frames", "%d:%d" % (frame, frame + 1), "-q")
            assert result.returncode == 0, result.stderr[-3000:]
            assert json.loads(result.stdout)["lens_distortion"] == (name == "lens")
            outputs[background] = cv2.imread(str(out / ("%06d.png" % frame)), cv2.IMREAD_UNCHANGED)
        alone, plate = outputs["none"], outputs["plate"]
        assert alone.shape == source.shape[:2] + (4,) and plate.shape == source.shape
        alpha = alone[..., 3]
        assert (alpha[away] == 0).all() and (alpha[inside] == 255).mean() > 0.95, (name, (alpha[inside] == 255).mean())
        laid = render.over(alone[..., :3], alpha[..., None].astype(np.float32) / 255.0, source)
        assert np.abs(laid.astype(int) - plate.astype(int)).max() <= 1, name
    refused = run("render", take, "-o", str(tmp_path / "alone.mp4"), "--background", "none", "-q")
    assert refused.returncode == 2 and "cannot hold" in refused.stderr and "FOLDER" in refused.stderr.upper()
    assert not (tmp_path / "alone.mp4").exists()


def test_the_room_without_the_person_is_the_empty_room(native, captured, clip, tmp_path):
    """The texture stage's room plate is the ground truth's empty room (its render without the actor) as
    closely as the video's own person-free pixels are; rendered from the source camera over it, the double
    walks through the empty room; other cameras and takes without one are refused clearly."""
    import cv2

    take, _ = captured
    manifest = native.read_take(take)
    record = manifest["room"]
    room = cv2.imread(os.path.join(take, record["plate"])).astype(float)
    truth = cv2.imread(os.path.join(clip, "cam1_plate.png")).astype(float)
    assert room.shape == truth.shape and record["frames"] >= 8 and record["never_free_share"] < 0.02

    def psnr(a, b, where):
        return 10 * np.log10(255.0 ** 2 / max(((a - b)[where] ** 2).mean(), 1e-9))

    video = cv2.VideoCapture(os.path.join(clip, "cam1.mp4"))
    video.set(cv2.CAP_PROP_POS_FRAMES, 30)
    frame = video.read()[1].astype(float)
    person = native.read_mask(os.path.join(take, manifest["frames"][30]["mask"])) > 0
    away = ~(cv2.dilate(person.astype(np.uint8), np.ones((25, 25), np.uint8)) > 0)
    floor = psnr(frame, truth, away)  # the codec's own error on the room
    assert psnr(room, truth, away) > floor - 1.0, (psnr(room, truth, away), floor)
    # Where the person stood in that frame the plate shows the room, not her.
    assert psnr(room, truth, person) > 30 and psnr(frame, truth, person) < 20

    out = tmp_path / "room.mp4"
    result = run("render", take, "-o", str(out), "--background", "room", "--engine", "workbench",
                 "--frames", "30:31", "-q")
    assert result.returncode == 0, result.stderr[-3000:]
    rendered = cv2.VideoCapture(str(out)).read()[1].astype(float)
    drawn = cv2.dilate(person.astype(np.uint8), np.ones((41, 41), np.uint8)) > 0
    assert psnr(rendered, truth, ~drawn) > 30   # around the double: the empty room
    assert np.abs(rendered - truth)[person].mean() > 20  # on it: the double, not the room

    refused = run("render", take, "-o", str(tmp_path / "no.mp4"), "--orbit", "45", "--background", "room", "-q")
    assert refused.returncode == 2 and "source camera" in refused.stderr
    bare = str(tmp_path / "bare")
    native.texture_take(take, output=bare, frame_window=0, room_plate=False)
    assert "room" not in native.read_take(bare) and not os.path.exists(os.path.join(bare, "room_plate.png"))
    refused = run("render", bare, "-o", str(tmp_path / "no.mp4"), "--background", "room", "-q")
    assert refused.returncode == 2 and "no room plate" in refused.stderr
    assert not (tmp_path / "no.mp4").exists()


def test_renders_go_through_the_cameras_lens(native, captured, tmp_path):
    """Blender films through a pinhole; `render` bends its image as the camera's lens does (OpenCV's model,
    as the whole pipeline projects). A copy of the take given a strong barrel lens, its camera turned 14
    degrees so the person sits off-centre, where the lens bends most: the rendered person lands where the
    native projection through that lens puts the double, and not where a pinhole would."""
    import cv2

    take, _ = captured
    frame = 30

    def variant(name, dist):
        folder = tmp_path / name
        shutil.copytree(take, folder)
        manifest = json.load(open(folder / "take.json"))
        turn = cv2.Rodrigues(np.array([0.0, np.radians(14.0), 0.0]))[0]  # about the camera's own centre
        manifest["camera"]["R"] = (turn @ np.array(manifest["camera"]["R"])).tolist()
        manifest["camera"]["t"] = (turn @ np.array(manifest["camera"]["t"]).ravel()).tolist()
        manifest["camera"]["dist"] = dist
        json.dump(manifest, open(folder / "take.json", "w"))
        out = tmp_path / (name + "_frames")
        result = run("render", str(folder), "-o", str(out) + os.sep, "--engine", "workbench", "--background", "none",
                     "--frames", "%d:%d" % (frame, frame + 1), "-q")
        assert result.returncode == 0, result.stderr[-3000:]
        assert json.loads(result.stdout)["lens_distortion"] == any(dist)
        # The rendered person where her alpha, warped through the lens with her, covers half the pixel or more.
        rendered = cv2.imread(str(out / ("%06d.png" % frame)), cv2.IMREAD_UNCHANGED)[..., 3] >= 128
        manifest = native.read_take(str(folder))
        camera = native.Camera.default_guess(*manifest["camera"]["image_size"])
        camera.K, camera.dist = np.array(manifest["camera"]["K"]), np.array(dist, float)
        camera.R, camera.t = np.array(manifest["camera"]["R"]), np.array(manifest["camera"]["t"])
        first, offsets = native.read_frame_surfaces(str(folder / "surface_frames.kgsurf"))
        record = manifest["frames"][frame]
        projected = native.render_mesh_mask(str(folder / "body_mesh.kgmesh"), manifest["body_model"], record["pose"],
                                            camera, offsets=offsets[frame - first].tolist()) > 0
        return rendered, projected

    def iou(a, b):
        return (a & b).sum() / max((a | b).sum(), 1)

    bent, through_lens = variant("lens", [-0.5, 0.15, 0.002, -0.001, 0.0])
    straight, pinhole = variant("pinhole", [0.0, 0.0, 0.0, 0.0, 0.0])
    assert iou(pinhole, through_lens) < 0.88, iou(pinhole, through_lens)  # the lens moves the person visibly
    assert iou(bent, through_lens) > 0.9 and iou(straight, pinhole) > 0.9, (iou(bent, through_lens),
                                                                            iou(straight, pinhole))
    assert iou(bent, through_lens) > iou(straight, through_lens) + 0.08  # measured 0.977 against 0.835


def test_eevee_and_cycles_show_the_texture_as_filmed(native, captured, clip, tmp_path):
    """The atlas holds the light the person was filmed in: rendered from the source camera with EEVEE and
    with Cycles the double shows the person's colours as filmed (in the mask, to within what Workbench's
    unlit atlas shows), not darkened or washed out by the render's own lighting."""
    import cv2

    take, _ = captured
    manifest = native.read_take(take)
    frame = 30
    video = cv2.VideoCapture(os.path.join(clip, "cam1.mp4"))
    video.set(cv2.CAP_PROP_POS_FRAMES, frame)
    real = video.read()[1].astype(float)
    person = native.read_mask(os.path.join(take, manifest["frames"][frame]["mask"])) > 0
    scores = {}
    for engine in ("workbench", "eevee", "cycles"):
        out = tmp_path / (engine + ".mp4")
        result = run("render", take, "-o", str(out), "--engine", engine, "--samples", "16", "--background", "room",
                     "--frames", "%d:%d" % (frame, frame + 1), "-q")
        assert result.returncode == 0, result.stderr[-3000:]
        rendered = cv2.VideoCapture(str(out)).read()[1].astype(float)
        scores[engine] = 10 * np.log10(255.0 ** 2 / ((rendered - real)[person] ** 2).mean())
        # Neither darker nor paler overall than the person.
        assert abs(rendered[person].mean() - real[person].mean()) < 20, (engine, rendered[person].mean(),
                                                                          real[person].mean())
    assert scores["eevee"] > scores["workbench"] - 1.5 and scores["cycles"] > scores["workbench"] - 2.0, scores
