"""The Capture operator inside a real Blender (run by tests/test_tracking.py).

    blender -b --factory-startup --python-exit-code 1 --python tests/blender/capture_operator.py -- VIDEO TAKE A:B

Enables the add-on from the source checkout, fills the Capture panel's
settings (the video's clean plate VIDEO_plate.png, masks "Fast"), runs
Kagemusha > Capture Video (in background mode it runs to the end before
returning), and checks the take and the operator's report. Prints "CAPTURE OK"
at the end. A missing video or clean plate must be reported, not raised.
"""
import os
import sys

import addon_utils
import bpy

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
argv = sys.argv[sys.argv.index("--") + 1:]
video, take, frames = argv
sys.path.insert(0, os.path.join(REPO, "addon"))
addon_utils.enable("kagemusha", default_set=True, handle_error=None)

settings = bpy.context.scene.kagemusha
settings.video_path = os.path.join(os.path.dirname(video), "no_such_video.mp4")
settings.take_dir = take
try:
    outcome = bpy.ops.kagemusha.capture()
except RuntimeError as exc:  # bpy.ops raises the operator's ERROR report
    outcome = str(exc)
assert "no_such_video.mp4" in str(outcome) and "not found" in str(outcome), outcome
assert not os.path.exists(take)

settings.video_path = video
settings.clean_plate_path = os.path.join(os.path.dirname(video), "no_such_plate.png")
try:
    outcome = bpy.ops.kagemusha.capture()
except RuntimeError as exc:
    outcome = str(exc)
assert "no_such_plate.png" in str(outcome) and "not found" in str(outcome), outcome
assert not os.path.exists(take)

plate = video[:-len(".mp4")] + "_plate.png"
settings.clean_plate_path = plate
settings.mask_mode = "fast"
settings.frames = frames
settings.smoothing = 2.0
settings.pose_prior = 10.0
settings.use_keypoints = False
result = bpy.ops.kagemusha.capture()
assert result == {"FINISHED"}, result
assert os.path.isfile(os.path.join(take, "take.json")), "no take written"
assert bpy.path.abspath(settings.take_dir).rstrip("/") == take
import json  # noqa: E402
stage = [s for s in json.load(open(os.path.join(take, "take.json")))["stages"] if s["name"] == "tracking"][0]
assert stage["settings"]["smoothing"] == 2.0, stage["settings"]
assert stage["settings"]["pose_prior_weight"] == 10.0, stage["settings"]
assert stage["settings"]["keypoint_weight"] == 0.0, stage["settings"]
stage_names = [s["name"] for s in json.load(open(os.path.join(take, "take.json")))["stages"]]
assert "keypoints" not in stage_names, stage_names
masks = [s for s in json.load(open(os.path.join(take, "take.json")))["stages"] if s["name"] == "silhouettes"][0]
assert masks["settings"]["mode_requested"] == "fast" and masks["settings"]["clean_plate"] == plate, masks["settings"]
print("CAPTURE OK")
