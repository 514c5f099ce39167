"""Shared pytest fixtures.

Rules every test here follows: data from ../shared/data and the built native
module are required under CI (CI=true: a missing one fails the test) and skip
with the reason elsewhere; nothing is mocked where the real thing runs here.
"""
import os
import shutil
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
