"""The three ways of changing a take's motion, as jobs: take in, new take out.

Shared by `./kagemusha retarget|edit|simulate` and the Blender operators.
Each returns a summary dict (also stored as the new take's stage record).
"""
import os
import time

import numpy as np

from . import edits as edits_lib
from . import mocap, motion_takes, physics, retarget, skeletons


def retarget_take(native, take, bvh_path, output, mapping_path=None, in_place=False, fps=None, progress=None):
    started = time.monotonic()
    manifest = native.read_take(take)
    retarget.person_shape(manifest)
    mapping = skeletons.load_map(mapping_path) if mapping_path else None
    clip = mocap.load_bvh(bvh_path, fps=fps or manifest["fps"], mapping=mapping)
    if progress:
        progress(0.05, f"{os.path.basename(bvh_path)}: {clip.frames} frames, skeleton {clip.mapping['name']}")
    settings = retarget.RetargetSettings(in_place=in_place)
    result = retarget.retarget(native, manifest, clip, settings, progress=_scaled(progress, 0.05, 0.9))
    summary = {
        "frames": len(result.poses), "fps": clip.fps, "skeleton": clip.mapping["name"],
        # the person's leg length over the mocap subject's: the root's travel is scaled by it
        "leg_ratio": round(result.scale / clip.mapping["unit_m"], 4),
        "contact_fraction": [round(float(v), 3) for v in result.contacts.mean(axis=0)],
        "foot_skate_cm_per_frame": round(retarget.foot_skate_cm(native, manifest["body_model"], result.poses,
                                                                result.contacts, result.placement.up), 4),
        "fit_rms_mm_median": round(float(np.median(result.fit_rms_m)) * 1000, 2),
        "limit_violations": retarget.limit_violations(native, result.poses),
    }
    new = motion_takes.with_synthetic_frames(manifest, result.poses, clip.fps,
                                             motion_takes.source_of_file(native, bvh_path, "bvh"))
    for frame, (left, right) in zip(new["frames"], result.contacts):
        frame["quality"]["flags"] += [f for f, on in (("contact_left", left), ("contact_right", right)) if on]
    settings_record = {"bvh": os.path.abspath(bvh_path), "mapping": mapping_path or clip.mapping["name"],
                       "in_place": in_place, "person_take": os.path.abspath(take)}
    _finish(native, take, output, new, "retarget", settings_record, started, summary, progress)
    return summary


def edit_take(native, take, edits_path, output, progress=None):
    started = time.monotonic()
    manifest = native.read_take(take)
    retarget.person_shape(manifest)
    edits = edits_lib.load_edits(edits_path)
    up = retarget.take_placement(native, manifest).up
    if progress:
        progress(0.1, f"applying {len(edits)} edit(s)")
    edited = edits_lib.apply_edits(native, manifest, edits, up)
    new = motion_takes.with_poses_on_video_frames(manifest, edited, "edited")
    summary = {"edits": len(edits), "frames_edited": len(edited), "frames": len(manifest["frames"]),
               "poses": sorted({e["name"] for e in edits})}
    _finish(native, take, output, new, "edit", {"edits": os.path.abspath(edits_path)}, started, summary, progress)
    return summary


def _finish(native, take, output, manifest, stage, settings, started, summary, progress):
    if progress:
        progress(0.95, "writing " + os.path.basename(os.path.abspath(output)))
    motion_takes.write(native, take, output, manifest, stage, settings, time.monotonic() - started, summary)
    if progress:
        progress(1.0, "done")


def _scaled(progress, start, end):
    if progress is None:
        return None
    return lambda fraction, message: progress(start + (end - start) * fraction, message)


# --- physics ------------------------------------------------------------------------------

def simulate_take(native, take, output, load_kg=0.0, load_site="hands", masses=None, speed=1.0, progress=None):
    """Re-simulate the take's motion with a physically simulated double (kagemusha_native.simulate_motion):
    changed part masses, a carried load, or a faster/slower motion. Writes the new take."""
    started = time.monotonic()
    manifest = native.read_take(take)
    new, summary = simulate_motion(native, manifest, load_kg, load_site, masses, speed, progress,
                                   source_take=os.path.join(take, "take.json"))
    settings_record = {"load_kg": load_kg, "load_site": load_site, "part_mass_kg": dict(masses or {}),
                       "speed": speed, "person_take": os.path.abspath(take)}
    _finish(native, take, output, new, "simulate", settings_record, started, summary, progress)
    return summary


def simulate_motion(native, manifest, load_kg=0.0, load_site="hands", masses=None, speed=1.0, progress=None,
                    source_take=None):
    """(new manifest, summary): the simulated motion, in memory (the Blender operator's job)."""
    retarget.person_shape(manifest)
    posed = motion_takes.posed_frames(manifest)
    if len(posed) < 2:
        raise ValueError("the take needs at least 2 posed frames to simulate: run './kagemusha capture' first")
    if not 0.25 <= speed <= 4.0:
        raise ValueError(f"speed {speed}: use a factor between 0.25 and 4")
    if load_kg < 0 or any(kg <= 0 for kg in (masses or {}).values()):
        raise ValueError("masses and loads must be positive (kg)")
    reference = [f["pose"] for f in posed]
    if speed != 1.0:
        reference = physics.resample_poses(reference, speed)
    poses, summary = simulate_poses(native, manifest, reference, load_kg, load_site, masses,
                                    _scaled(progress, 0.0, 0.9))
    summary.update({"frames": len(poses), "speed": speed, "load_kg": load_kg, "load_site": load_site,
                    "part_mass_kg": dict(masses or {})})
    if speed == 1.0:
        new = motion_takes.with_poses_on_video_frames(manifest, {f["index"]: p for f, p in zip(posed, poses)},
                                                      "simulated")
    else:
        source = motion_takes.source_of_file(native, source_take, "kagemusha-take") if source_take else \
            {"path": manifest["source"]["path"], "codec": "kagemusha-take"}
        new = motion_takes.with_synthetic_frames(manifest, poses, manifest["fps"], source)
    return new, summary


def simulate_poses(native, manifest, reference, load_kg=0.0, load_site="hands", masses=None, progress=None):
    """(simulated poses, summary) for `reference` poses at the take's frame rate, in its world."""
    placement = retarget.take_placement(native, manifest)
    # The floor is left to the simulation, fitted to where the reference's own feet stand: a tracked
    # foot a few centimetres off the calibrated floor would otherwise stand in it or on air.
    settings = {"load_kg": float(load_kg), "load_site": load_site, "part_mass_kg": dict(masses or {}),
                "up": list(placement.up)}
    result = native.simulate_motion(manifest["body_model"], reference, manifest["fps"], settings, progress=progress)
    summary = physics.summary(result)
    summary["seconds_per_motion_second"] = round(result["seconds"] / (len(reference) / manifest["fps"]), 3)
    return [dict(p, confidence=1.0, source="physics") for p in result["poses"]], summary
