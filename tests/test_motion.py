"""Changing the captured person's motion: pose edits, another person's mocap, physics.

The person is the conftest's captured walk (the MakeHuman actor rendered by
bench/groundtruth, captured by `./kagemusha capture`); the other people's
motions are the shared CMU clips on two different skeletons.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "addon"))
from kagemusha.core import mocap, physics, retarget, rig  # noqa: E402

KAGEMUSHA = [sys.executable, os.path.join(REPO, "kagemusha")]


def run(*args, timeout=600):
    return subprocess.run(KAGEMUSHA + list(args), capture_output=True, text=True, timeout=timeout)


def joints(native, manifest):
    return np.array([native.model_joints(f["pose"], manifest["body_model"]) for f in manifest["frames"]])


@pytest.fixture(scope="module")
def person(captured_walk):
    return captured_walk[0]


@pytest.fixture(scope="module")
def retargeted_walk(native, person, shared_data, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("retarget") / "walk")
    bvh = str(shared_data / "mocap" / "cmu_02_01_walk.bvh")
    result = run("retarget", person, "--bvh", bvh, "-o", out, "-q")
    assert result.returncode == 0, result.stderr[-3000:]
    return out, bvh, json.loads(result.stdout)


def test_retargeted_walk_plants_the_feet_and_keeps_the_limits(native, person, retargeted_walk):
    out, bvh, summary = retargeted_walk
    assert native.validate_take(out) == []
    manifest = native.read_take(out)
    source = native.read_take(person)
    # 343 frames at 120 fps played at the take's 60 fps
    assert len(manifest["frames"]) == summary["frames"] == 171
    assert manifest["source"]["codec"] == "bvh" and manifest["fps"] == source["fps"]
    assert manifest["body_model"]["mesh"] == source["body_model"]["mesh"]  # the same person, mesh and textures
    assert os.path.isfile(os.path.join(out, manifest["body_model"]["mesh"]["file"]))
    clip = mocap.load_bvh(bvh, fps=manifest["fps"])
    result = retarget.Retargeted(None, np.array([[("contact_left" in f["quality"]["flags"]),
                                                  ("contact_right" in f["quality"]["flags"])]
                                                 for f in manifest["frames"]]), None, 0, None)
    up = np.array([0.0, 0.0, 1.0])
    poses = [f["pose"] for f in manifest["frames"]]
    skate = retarget.foot_skate_cm(native, manifest["body_model"], poses, result.contacts, up)
    naive = retarget.naive_copy(native, source, clip)
    naive_skate = retarget.foot_skate_cm(native, manifest["body_model"], naive, result.contacts, up)
    assert 0.2 < result.contacts.mean() < 0.8       # a walk: each foot on the floor a good part of the time
    assert skate <= 1.0 and skate < 0.5 * naive_skate, (skate, naive_skate)
    assert summary["limit_violations"] == 0 and retarget.limit_violations(native, poses) == 0
    # the root travels the source's distance scaled by the leg ratio
    j = joints(native, manifest)
    hips = 0.5 * (j[:, 8] + j[:, 11])
    travel = np.linalg.norm((hips[-1] - hips[0])[:2])
    points = mocap.named_points(clip.joints, clip.toes)["hips"] * clip.mapping["unit_m"]
    source_travel = np.linalg.norm((points[-1] - points[0])[[0, 2]])  # BVH: y up
    assert abs(travel - source_travel * summary["leg_ratio"]) < 0.05 * source_travel, (travel, source_travel)
    # the feet stand on the calibrated floor (z = 0): the lower ankle at ankle height most of the time
    ankle_low = np.percentile(np.minimum(j[:, 10, 2], j[:, 13, 2]), 25)
    assert abs(ankle_low - retarget.ANKLE_HEIGHT_PER_STATURE * manifest["body_model"]["height"]) < 0.01


def test_a_second_skeleton_is_detected_or_given_by_a_map_file(native, person, shared_data, tmp_path):
    bvh = str(shared_data / "mocap" / "cmu_07_12_walk_brisk_iclone.bvh")
    mapping = os.path.join(REPO, "addon", "kagemusha", "data", "skeletons", "iclone_cc_motion_dummy.json")
    detected = run("retarget", person, "--bvh", bvh, "-o", str(tmp_path / "a"), "-q")
    given = run("retarget", person, "--bvh", bvh, "-o", str(tmp_path / "b"), "-q", "--mapping", mapping)
    assert detected.returncode == 0 and given.returncode == 0, detected.stderr + given.stderr
    a, b = json.loads(detected.stdout), json.loads(given.stdout)
    assert a["skeleton"] == "iclone_cc_motion_dummy" and a["foot_skate_cm_per_frame"] == b["foot_skate_cm_per_frame"]
    assert a["foot_skate_cm_per_frame"] <= 1.0 and min(a["contact_fraction"]) > 0.2


def test_retarget_errors_are_clear_and_write_nothing(native, person, shared_data, tmp_path):
    out = str(tmp_path / "out")
    missing = run("retarget", person, "--bvh", str(tmp_path / "nope.bvh"), "-o", out)
    assert missing.returncode == 2 and "BVH file not found" in missing.stderr
    broken = tmp_path / "broken.bvh"
    broken.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")
    bad = run("retarget", person, "--bvh", str(broken), "-o", out)
    assert bad.returncode == 2 and "not a readable BVH" in bad.stderr, bad.stderr
    odd = tmp_path / "odd.bvh"
    odd.write_text("HIERARCHY\nROOT Pelvis\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                   " End Site\n {\n OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n0 0 1\n")
    unknown = run("retarget", person, "--bvh", str(odd), "-o", out)
    assert unknown.returncode == 2 and "no shipped skeleton map fits" in unknown.stderr, unknown.stderr
    bad_map = tmp_path / "map.json"
    bad_map.write_text(json.dumps({"format": "kagemusha-skeleton-map", "format_version": 1, "unit_m": 1,
                                   "joints": {"Head": "Head"}, "toes": {"left": "a", "right": "b"}}))
    incomplete = run("retarget", person, "--bvh", str(shared_data / "mocap" / "cmu_02_01_walk.bvh"), "-o", out,
                     "--mapping", str(bad_map))
    assert incomplete.returncode == 2 and "field 'joints': missing Neck" in incomplete.stderr, incomplete.stderr
    same = run("retarget", person, "--bvh", str(shared_data / "mocap" / "cmu_02_01_walk.bvh"), "-o", person)
    assert same.returncode == 2 and "new take" in same.stderr
    assert not os.path.exists(out)


def write_edits(path, edits):
    path.write_text(json.dumps({"format": "kagemusha-edits", "format_version": 1, "edits": edits}))
    return str(path)


@pytest.fixture(scope="module")
def edited(native, person, tmp_path_factory):
    folder = tmp_path_factory.mktemp("edit")
    frames = [f["index"] for f in native.read_take(person)["frames"] if f.get("pose")]
    edit = {"pose": "kneeling_left_hand_raised", "frames": [frames[10], frames[40]], "blend_frames": 6}
    out = str(folder / "kneel")
    result = run("edit", person, "--edits", write_edits(folder / "edits.json", [edit]), "-o", out, "-q")
    assert result.returncode == 0, result.stderr[-3000:]
    return out, edit


def test_kneeling_with_the_left_hand_raised(native, person, edited):
    out, edit = edited
    source, manifest = native.read_take(person), native.read_take(out)
    assert native.validate_take(out) == []
    a, b = edit["frames"]
    middle = (a + b) // 2
    before, after = joints(native, source), joints(native, manifest)
    i = [f["index"] for f in manifest["frames"]].index(middle)
    height = manifest["body_model"]["height"]
    # the left hand above the head; the right knee down near the floor, the body grounded where the
    # captured one touched it (the lowest knee or ankle at the same height); the hips lower
    assert after[i, 4, 2] > after[i, 0, 2] + 0.1
    ground = (9, 10, 12, 13)
    assert abs(min(after[i, k, 2] for k in ground) - min(before[i, k, 2] for k in ground)) < 0.01
    assert after[i, 12, 2] < 0.15
    assert after[i, 12, 2] < before[i, 12, 2] - 0.2
    assert after[i, 8, 2] < before[i, 8, 2] - 0.25 * height / 1.7
    # untouched outside the edit, the video frames and masks kept (the plate still works)
    outside = [k for k, f in enumerate(manifest["frames"]) if f["index"] < a - edit["blend_frames"]]
    assert outside and np.allclose(after[outside], before[outside], atol=1e-9)
    assert all(f["mask"] for f in manifest["frames"]) and manifest["source"] == source["source"]
    assert "edited" in manifest["frames"][i]["quality"]["flags"]
    assert all(native.pose_limit_violation(f["pose"]) < 1e-9 for f in manifest["frames"])


def test_edit_errors_name_the_problem(person, tmp_path):
    out = str(tmp_path / "out")
    cases = [([{"pose": "moonwalk"}], "unknown pose 'moonwalk'"),
             ([{"offsets_deg": {"tail": [1, 2, 3]}}], "unknown or unmovable part 'tail'"),
             ([{"offsets_deg": {"head": [1, 2]}}], "expected [x, y, z] degrees"),
             ([{"pose": "sitting", "frames": [9, 3]}], "first <= last"),
             ([{"pose": "sitting", "frames": [100000, 100010]}], "no edit touches")]
    for n, (edits, message) in enumerate(cases):
        result = run("edit", person, "--edits", write_edits(tmp_path / f"e{n}.json", edits), "-o", out)
        assert result.returncode == 2 and message in result.stderr, (message, result.stderr)
    assert not os.path.exists(out)


def room_plate_file(take):
    return json.load(open(os.path.join(take, "take.json")))["room"]["plate"]


def test_derived_takes_render_and_refuse_a_plate_they_do_not_have(retargeted_walk, tmp_path):
    out, _, _ = retargeted_walk
    video = str(tmp_path / "walk.mp4")
    result = run("render", out, "-o", video, "--orbit", "90", "--distance", "6", "--engine", "workbench",
                 "--scale", "0.25", "--frames", "0:4", "-q", timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads(result.stdout)["frames"] == 4 and os.path.getsize(video) > 1000
    plate = run("render", out, "-o", str(tmp_path / "p.mp4"), "--background", "plate", "-q")
    assert plate.returncode == 2 and "not filmed" in plate.stderr, plate.stderr
    # Another person's motion, re-filmed from the source camera in this person's room.
    import cv2

    room = str(tmp_path / "room.mp4")
    result = run("render", out, "-o", room, "--background", "room", "--engine", "workbench", "--scale", "0.5",
                 "--frames", "0:1", "-q", timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    frame = cv2.VideoCapture(room).read()[1].astype(float)
    backdrop = cv2.imread(os.path.join(out, room_plate_file(out)))
    backdrop = cv2.resize(backdrop, frame.shape[1::-1], interpolation=cv2.INTER_AREA).astype(float)
    same = np.abs(frame - backdrop).max(axis=2) < 24
    assert 0.5 < same.mean() < 0.995, same.mean()  # the room around, the double on it


def test_motion_operators_in_blender(native, person, edited, retargeted_walk, blender_binary, tmp_path):
    edited_take, _ = edited
    out, bvh, _ = retargeted_walk
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "scripts")
    env["BLENDER_USER_CONFIG"] = str(tmp_path / "config")
    script = os.path.join(REPO, "tests", "blender", "motion_ops.py")
    result = subprocess.run([blender_binary, "-b", "--factory-startup", "--python-exit-code", "1", "--python", script,
                             "--", person, edited_take, bvh, out], capture_output=True, text=True, env=env,
                            timeout=900)
    assert result.returncode == 0 and "MOTION OK" in result.stdout, (result.stdout + result.stderr)[-4000:]


@pytest.fixture(scope="module")
def simulated(native, person, tmp_path_factory):
    folder = tmp_path_factory.mktemp("simulate")
    out = {}
    for name, extra in (("plain", []), ("hands", ["--load-kg", "20", "--load-on", "hands"]),
                        ("back", ["--load-kg", "20", "--load-on", "back"])):
        result = run("simulate", person, "-o", str(folder / name), "-q", *extra, timeout=900)
        assert result.returncode == 0, result.stderr[-3000:]
        out[name] = (str(folder / name), json.loads(result.stdout))
    return out


def test_unchanged_physics_replays_the_motion(native, person, simulated):
    take, summary = simulated["plain"]
    assert native.validate_take(take) == []
    manifest, source = native.read_take(take), native.read_take(person)
    assert summary["joint_error_mm_mean"] < 50.0, summary
    errors = np.linalg.norm(joints(native, manifest) - joints(native, source), axis=2).mean(axis=1) * 1000
    assert abs(errors.mean() - summary["joint_error_mm_mean"]) < 0.5      # the summary says what the take holds
    assert all("simulated" in f["quality"]["flags"] for f in manifest["frames"] if f.get("pose"))
    assert manifest["source"] == source["source"]                          # same speed: still the video's frames


def test_a_carried_load_changes_the_motion_plausibly(native, simulated):
    plain, hands, back = (simulated[k][1] for k in ("plain", "hands", "back"))
    # a person keeps their centre of mass over the feet: back with a load in front, forward with a backpack
    assert hands["trunk_lean_deg"] < plain["trunk_lean_deg"] - 1.0, (hands, plain)
    assert back["trunk_lean_deg"] > plain["trunk_lean_deg"] + 1.0, (back, plain)
    # and sinks a little under 20 kg more (2-5 mm: the pelvis assist takes part of the weight, docs/motion.md)
    assert hands["pelvis_height_m"] < plain["pelvis_height_m"] - 0.001
    assert hands["masses_kg"]["load"] == pytest.approx(20.0)
    # the box Blender shows: in front of the body when carried, behind it as a backpack, none unloaded
    for name, side in (("hands", 1.0), ("back", -1.0)):
        manifest = native.read_take(simulated[name][0])
        load = physics.carried_load(native, manifest)
        poses = [f["pose"] for f in manifest["frames"] if f.get("pose")]
        forward = np.array([rig.rotation_matrix(p["root_rotation"])[:, 2] @ (c - p["root_position"])
                            for p, c in zip(poses, load["locations"])])
        assert load["site"] == name and len(load["frames"]) == len(poses) and np.all(side * forward > 0.05)
    assert physics.carried_load(native, native.read_take(simulated["plain"][0])) is None


def test_heavier_part_faster_motion_and_bad_input(native, person, simulated, tmp_path):
    heavy = run("simulate", person, "-o", str(tmp_path / "heavy"), "-q", "--mass", "left_forearm=8")
    assert heavy.returncode == 0, heavy.stderr[-2000:]
    plain = native.read_take(simulated["plain"][0])
    moved = np.linalg.norm(joints(native, native.read_take(str(tmp_path / "heavy")))[:, 4]
                           - joints(native, plain)[:, 4], axis=1)
    assert json.loads(heavy.stdout)["masses_kg"]["left_forearm"] == pytest.approx(8.0)
    assert moved.max() > 0.005   # the left wrist moves differently with an 8 kg forearm
    fast = run("simulate", person, "-o", str(tmp_path / "fast"), "-q", "--speed", "1.5")
    assert fast.returncode == 0, fast.stderr[-2000:]
    manifest = native.read_take(str(tmp_path / "fast"))
    posed = len([f for f in native.read_take(person)["frames"] if f.get("pose")])
    assert abs(len(manifest["frames"]) - (posed - 1) / 1.5 - 1) <= 1
    assert manifest["source"]["codec"] == "kagemusha-take" and native.validate_take(str(tmp_path / "fast")) == []
    for args, message in ((["--mass", "tail=3"], "tail"), (["--mass", "left_forearm=x"], "expected PART=KG"),
                          (["--load-kg", "-5"], "positive"), (["--speed", "9"], "between 0.25 and 4")):
        bad = run("simulate", person, "-o", str(tmp_path / "bad"), *args)
        assert bad.returncode == 2 and message in bad.stderr, (args, bad.stderr)
    assert not os.path.exists(tmp_path / "bad")


def test_in_place_keeps_the_root_over_its_start(native, person, shared_data, tmp_path):
    out = str(tmp_path / "in_place")
    result = run("retarget", person, "--bvh", str(shared_data / "mocap" / "cmu_02_01_walk.bvh"), "-o", out, "-q",
                 "--in-place")
    assert result.returncode == 0, result.stderr[-2000:]
    j = joints(native, native.read_take(out))
    hips = 0.5 * (j[:, 8] + j[:, 11])
    assert np.linalg.norm(hips[:, :2] - hips[0, :2], axis=1).max() < 0.05
    assert np.ptp(hips[:, 2]) > 0.01      # the walk's bounce is kept
