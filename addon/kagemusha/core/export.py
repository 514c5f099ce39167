"""Exports of a take's tracked motion (plain Python over the native module)."""
import json
import os
import tempfile


def joints_document(native, manifest):
    """The 14 CMU joints of every posed frame, in the ground truth's joints3d.json layout.

    Coordinates are the take's world frame: the calibration's world when the take
    was captured with --calib, else the camera's own frame (x right, y down, z ahead).
    Frames without a pose hold null.
    """
    shape = manifest.get("body_model")
    frames, indices, sources = [], [], []
    for frame in manifest["frames"]:
        indices.append(frame["index"])
        pose = frame.get("pose")
        if pose is None:
            frames.append(None)
            sources.append(None)
            continue
        frames.append([[round(c, 6) for c in joint] for joint in native.model_joints(pose, shape)])
        sources.append(pose.get("source"))
    calibrated = manifest["camera"]["source"] == "calibration"
    return {
        "joints": list(native.cmu_joint_names()),
        "fps": manifest["fps"],
        "units": "m",
        "frame": "calibration_world" if calibrated else "camera",
        "camera": manifest["camera"]["name"],
        "frame_indices": indices,
        "pose_sources": sources,
        "frames": frames,
    }


def write_json_atomically(path, document):
    """Write JSON to a temporary file beside `path`, then rename it into place."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(handle, "w") as out:
            json.dump(document, out)
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
