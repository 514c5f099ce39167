"""bench/silhouettes --smoke: the benchmark runs end to end and reports sane figures.

The smoke profile renders a tiny ground-truth clip (320x180, 1 camera, 12
frames; cached in build/bench/ by bench/groundtruth, about 60 s the first time
on a loaded 2-core machine, a few seconds afterwards), extracts masks from it
with the median background and with the clean plate, and times 40 frames of one
shared 1080x1920 video.  Blender, ffmpeg, the shared data or the native module
missing: skipped here, failed under CI=true (see conftest.py).
"""
import json
import math
import os
import shutil
import subprocess
import sys

import pytest

from conftest import require

pytestmark = [pytest.mark.blender, pytest.mark.shared_data, pytest.mark.slow]

REQUIRED = ("iou_median_bg", "iou_clean_plate", "speed_vs_decode", "peak_rss_mb")


def test_smoke_run_reports_required_figures(repo_root, shared_data, native, blender_binary):
    require(shutil.which("ffmpeg") is not None, "ffmpeg is not installed (bench/groundtruth encodes with it)")
    require((shared_data / "mocap" / "cmu_02_01_walk.bvh").is_file(), "mocap clip cmu_02_01_walk.bvh missing")
    require((shared_data / "makehuman" / "base.obj").is_file(), "MakeHuman assets missing")
    require((shared_data / "videos" / "pose2sim_single_cam01.mp4").is_file(), "pose2sim_single_cam01.mp4 missing")
    env = dict(os.environ, KAGEMUSHA_SHARED_DATA=str(shared_data), BLENDER=blender_binary)
    proc = subprocess.run([sys.executable, str(repo_root / "bench" / "silhouettes"), "--smoke"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert lines, "no stdout"
    result = json.loads(lines[-1])
    for key in REQUIRED:
        value = result.get(key)
        assert isinstance(value, (int, float)) and math.isfinite(value), (key, value)
    assert 0.0 <= result["iou_median_bg"] <= 1.0
    assert 0.0 <= result["iou_clean_plate"] <= 1.0
    # A person against a rendered clean plate must be found at least roughly.
    assert result["iou_clean_plate"] > 0.2, result["iou_detail"]["plate_fast"]
    assert 0.0 < result["speed_vs_decode"] < 100.0
    assert 10.0 < result["peak_rss_mb"] < 64 * 1024
    assert result["profile"] == "smoke"
