"""One video in, one tracked, textured take out: silhouettes -> keypoints -> initial pose -> tracking -> texture.

Plain Python over the native module (no bpy), shared by `./kagemusha capture`
and the Blender operator. The take is assembled in a staging folder beside the
target and moved into place only when every stage has finished, so a failed or
cancelled capture leaves no half-made take (and an older take at the same path
survives until the new one is complete).
"""
import os
import shutil
import tempfile

# Share of the whole capture each stage takes, for one progress bar.
STAGES = (("silhouettes", 0.0, 0.45), ("keypoints", 0.45, 0.5), ("initial pose", 0.5, 0.7), ("tracking", 0.7, 0.9),
          ("texture", 0.9, 1.0))
NO_KEYPOINT_MODEL = "no keypoint model installed (tools/setup_keypoints.py): the silhouette alone"


def _stage_progress(progress, index):
    name, start, end = STAGES[index]

    def report(fraction, message):
        if progress is None:
            return True
        return progress(start + (end - start) * fraction, "%s: %s" % (name, message))

    return report


def _replace_folder(staging, target):
    """Move `staging` to `target`; an existing take there is removed only after the move."""
    old = None
    if os.path.exists(target):
        old = tempfile.mkdtemp(prefix=os.path.basename(target) + ".old-", dir=os.path.dirname(target))
        os.rmdir(old)
        os.rename(target, old)
    try:
        os.rename(staging, target)
    except OSError:
        if old:
            os.rename(old, target)
        raise
    if old:
        shutil.rmtree(old, ignore_errors=True)


def capture(native, video, output, silhouettes=None, init=None, track=None, texture=None, progress=None,
            keypoints=True):
    """Run the stages; returns {"take", "silhouettes", "keypoints", "initial_pose", "tracking", "texture"} reports.

    `silhouettes`, `init`, `track`: keyword arguments for native.extract_silhouettes,
    native.estimate_take_initial_pose, native.track_take and native.texture_take.
    `keypoints`: run the keypoint stage where its optional model is installed (the
    report then says it was skipped, and why, where it is not); False: never.
    """
    output = os.path.abspath(output)
    parent = os.path.dirname(output)
    os.makedirs(parent, exist_ok=True)
    workspace = tempfile.mkdtemp(prefix="." + os.path.basename(output) + ".capturing-", dir=parent)
    staging = os.path.join(workspace, "take")
    try:
        reports = {"take": output}
        reports["silhouettes"] = native.extract_silhouettes(video, staging, progress=_stage_progress(progress, 0),
                                                            **(silhouettes or {}))
        if not keypoints:
            reports["keypoints"] = {"skipped": "turned off"}
        elif not native.keypoint_model():
            reports["keypoints"] = {"skipped": NO_KEYPOINT_MODEL}
        else:
            reports["keypoints"] = native.detect_take_keypoints(staging, progress=_stage_progress(progress, 1))
        reports["initial_pose"] = native.estimate_take_initial_pose(staging, progress=_stage_progress(progress, 2),
                                                                    **(init or {}))
        reports["tracking"] = native.track_take(staging, progress=_stage_progress(progress, 3), **(track or {}))
        reports["texture"] = native.texture_take(staging, progress=_stage_progress(progress, 4), **(texture or {}))
        _replace_folder(staging, output)
        return reports
    finally:
        shutil.rmtree(workspace, ignore_errors=True)
