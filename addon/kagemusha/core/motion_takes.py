"""New takes made from a take's person and a changed motion (edit, retarget, simulate).

A derived take keeps the person (body model, mesh, textures) and replaces the
motion. Where the frames still match the video one to one (joint-angle edits,
a re-simulation at the same speed) they keep their masks and video frame
numbers, so the source plate still works. Where they do not (a mocap clip, a
changed speed), `source` names where the motion came from (`codec` "bvh" or
"kagemusha-take"), the frames are numbered 0..N-1 without masks and carry the
flag `synthetic_motion` (docs/take-format.md, "Derived takes").
"""
import copy
import os

DERIVED_CODECS = ("bvh", "kagemusha-take")
SYNTHETIC_FLAG = "synthetic_motion"


def frames_follow_video(manifest):
    """True when frame i of the take is frame `index` of its source video."""
    return manifest["source"].get("codec") not in DERIVED_CODECS


def posed_frames(manifest):
    return [f for f in manifest["frames"] if f.get("pose")]


def with_poses_on_video_frames(manifest, poses_by_index, flag):
    """A copy of the manifest whose frames (same video frames) carry new poses."""
    out = copy.deepcopy(manifest)
    for frame in out["frames"]:
        pose = poses_by_index.get(frame["index"])
        if pose is None:
            continue
        frame["pose"] = pose
        flags = frame["quality"].setdefault("flags", [])
        if flag not in flags:
            flags.append(flag)
    return out


def with_synthetic_frames(manifest, poses, fps, source):
    """A copy of the manifest whose frames are a new motion of len(poses) frames at `fps`.

    `source`: {"path", "sha256", "size_bytes", "codec"} of where the motion came from."""
    out = copy.deepcopy(manifest)
    width, height = out["camera"]["image_size"]
    out["source"] = {"path": os.path.abspath(source["path"]), "sha256": source.get("sha256", ""),
                     "size_bytes": int(source.get("size_bytes", 0)), "frame_count": len(poses), "fps": float(fps),
                     "width": int(width), "height": int(height), "rotation_degrees": 0, "codec": source["codec"]}
    out["frame_range"] = {"begin": 0, "end": len(poses)}
    out["fps"] = float(fps)
    out["frames"] = [{"index": i, "mask": None, "pose": pose,
                      "quality": {"person_found": True, "mask_area": 0.0, "mask_confidence": 0.0,
                                  "flags": [SYNTHETIC_FLAG]}}
                     for i, pose in enumerate(poses)]
    return out


def write(native, source_take, target_take, manifest, stage, settings, seconds, summary):
    """Validate and write atomically with the stage that made it recorded (the person's mesh and
    textures come along)."""
    if os.path.abspath(source_take) == os.path.abspath(target_take):
        raise ValueError("write the changed motion to a new take (-o): the captured take stays as it is")
    native.write_derived_take(source_take, target_take, manifest, stage, settings, seconds, summary)


def source_of_file(native, path, codec):
    return {"path": path, "sha256": native.sha256_file(path), "size_bytes": os.path.getsize(path), "codec": codec}
