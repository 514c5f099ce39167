"""Runs tests/blender/addon_smoke.py inside a real Blender (background mode).

    /usr/bin/python3 -m pytest tests/test_addon_blender.py

Blender is found as $BLENDER or `blender` on PATH.  When Blender or the
built native module is missing the tests skip, or fail when CI=true.
Every Blender run gets its own temporary user scripts/config folders.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

MODULE = "kagemusha_native"
BLENDER_TIMEOUT_S = 300


@pytest.fixture(scope="session")
def repo_root():
    return Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def blender():
    path = os.environ.get("BLENDER") or shutil.which("blender")
    if not path:
        _missing("Blender is not installed (apt-get install blender, or set $BLENDER)")
    return path


@pytest.fixture(scope="session")
def native_version(repo_root):
    directory = repo_root / "build" / "python"
    if not list(directory.glob(MODULE + "*.so")):
        _missing(f"the native module is not built ({directory}/{MODULE}*.so missing; run the CMake build)")
    code = f"import sys; sys.path.insert(0, {str(directory)!r}); import {MODULE}; print({MODULE}.__version__)"
    result = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, check=True)
    return result.stdout.strip()


def _missing(reason):
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: required)")
    pytest.skip(reason)


def package(repo_root, out_dir, *extra):
    result = subprocess.run(
        [sys.executable, str(repo_root / "tools" / "package_addon.py"), "--out-dir", str(out_dir), *extra],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    return out_dir / "kagemusha_addon.zip"


def run_smoke(blender, repo_root, tmp_path, addon, *expect):
    env = {k: v for k, v in os.environ.items() if k not in ("KAGEMUSHA_NATIVE_PATH", "PYTHONPATH")}
    env["BLENDER_USER_SCRIPTS"] = str(tmp_path / "user" / "scripts")
    env["BLENDER_USER_CONFIG"] = str(tmp_path / "user" / "config")
    command = [
        blender, "-b", "--factory-startup", "--python-exit-code", "1",
        "--python", str(repo_root / "tests" / "blender" / "addon_smoke.py"), "--", str(addon), *expect,
    ]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=BLENDER_TIMEOUT_S)
    (tmp_path / "blender.log").write_text(result.stdout + result.stderr)
    return result


def assert_smoke_ok(result, *expected_lines):
    log = result.stdout + result.stderr
    failed = [line for line in log.splitlines() if line.startswith("SMOKE FAIL")]
    assert result.returncode == 0 and not failed, f"exit {result.returncode}, {failed}\n{log[-4000:]}"
    lines = set(result.stdout.splitlines())
    for line in ("SMOKE OK", "SMOKE PASS: [3] panels unregistered", "SMOKE PASS: [3] panels registered",
                 *expected_lines):
        assert line in lines, f"missing line {line!r}\n{result.stdout[-4000:]}"


def test_zip_with_native_module(blender, repo_root, native_version, tmp_path):
    addon_zip = package(repo_root, tmp_path / "out")
    result = run_smoke(blender, repo_root, tmp_path, addon_zip,
                       "--expect-version", native_version, "--expect-source", "bundled")
    assert_smoke_ok(
        result,
        "SMOKE PASS: [0] operators registered",
        f"SMOKE PASS: status version {native_version} == {MODULE}.__version__ == {native_version}",
        f"SMOKE PASS: panel shows version {native_version}",
        "SMOKE PASS: found via 'bundled'",
    )


def test_zip_without_native_module_shows_error_box(blender, repo_root, tmp_path):
    addon_zip = package(repo_root, tmp_path / "out", "--no-native")
    result = run_smoke(blender, repo_root, tmp_path, addon_zip, "--expect-missing")
    assert_smoke_ok(
        result,
        "SMOKE PASS: [0] panels registered",
        "SMOKE PASS: loader status is not ok",
        "SMOKE PASS: panel shows the error box",
        "SMOKE PASS: Retry operator runs",
        "SMOKE PASS: Show diagnostics operator runs",
    )


def test_source_checkout_finds_build_python(blender, repo_root, native_version, tmp_path):
    result = run_smoke(blender, repo_root, tmp_path, repo_root / "addon" / "kagemusha",
                       "--expect-version", native_version, "--expect-source", "source checkout")
    assert_smoke_ok(result, "SMOKE PASS: found via 'source checkout'")


def test_preferences_path_loads_module(blender, repo_root, native_version, tmp_path):
    addon_zip = package(repo_root, tmp_path / "out", "--no-native")
    result = run_smoke(blender, repo_root, tmp_path, addon_zip, "--expect-version", native_version,
                       "--expect-source", "preferences",
                       "--preferences-path", str(repo_root / "build" / "python"))
    assert_smoke_ok(result, "SMOKE PASS: preferences draw the native path field",
                    "SMOKE PASS: found via 'preferences'")


def test_smoke_script_fails_on_wrong_expectation(blender, repo_root, tmp_path):
    """Guards the guard: a failing check must make Blender exit non-zero."""
    addon_zip = package(repo_root, tmp_path / "out", "--no-native")
    result = run_smoke(blender, repo_root, tmp_path, addon_zip, "--expect-version", "no-such-version")
    assert result.returncode != 0
    assert "SMOKE FAIL: loader status is ok" in result.stdout
