"""Shared pytest fixtures.

Rules every test here follows: data from ../shared/data and the built native
module are required under CI (CI=true: a missing one fails the test) and skip
with the reason elsewhere; nothing is mocked where the real thing runs here.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO / "build" / "python"), str(REPO / "addon")]

IN_CI = os.environ.get("CI") == "true"


def require(condition, reason):
    """Fail under CI, skip elsewhere, when `condition` is false."""
    if condition:
        return
    if IN_CI:
        pytest.fail(f"required under CI: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def repo_root():
    return REPO


@pytest.fixture(scope="session")
def shared_data():
    path = Path(os.environ.get("KAGEMUSHA_SHARED_DATA", REPO.parent / "shared" / "data"))
    require(path.is_dir(), f"shared footage not found at {path}")
    return path


@pytest.fixture(scope="session")
def native():
    try:
        import kagemusha_native
    except ImportError as exc:
        require(False, f"native module not built ({exc}); run `make build`")
    return kagemusha_native


@pytest.fixture(scope="session")
def blender_binary():
    path = shutil.which("blender")
    require(path is not None, "blender is not installed (apt-get install blender)")
    return path


# A 60 fps walk (1 s, 480x270) that bench/groundtruth renders of the MakeHuman actor doing CMU 02_01,
# cached in build/test_cache; and its capture into a take (tracking, mesh, texture), made once per session.
WALK_CLIP = REPO / "build" / "test_cache" / "track_walk_60fps"


@pytest.fixture(scope="session")
def walk_clip(native, shared_data, blender_binary):
    args = ["--bvh", str(shared_data / "mocap" / "cmu_02_01_walk.bvh"), "--seed", "21", "--frames", "40:160",
            "--fps", "60", "--size", "480x270", "--cameras", "1", "-o", str(WALK_CLIP)]
    result = subprocess.run([sys.executable, str(REPO / "bench" / "groundtruth")] + args,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    return str(WALK_CLIP)


@pytest.fixture(scope="session")
def captured_walk(native, walk_clip, tmp_path_factory):
    take = str(tmp_path_factory.mktemp("capture") / "take")
    result = subprocess.run([sys.executable, str(REPO / "kagemusha"), "capture", os.path.join(walk_clip, "cam1.mp4"),
                             "-o", take, "-q", "--mattes", os.path.join(walk_clip, "masks", "cam1"),
                             "--calib", os.path.join(walk_clip, "calibration.json"), "--camera", "cam1"],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    return take, json.loads(result.stdout)
