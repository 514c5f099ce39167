"""Tests of the add-on's plain-Python side, outside Blender.

    /usr/bin/python3 -m pytest tests/test_addon_core.py

Each loader test runs in a fresh interpreter (python -I) whose sys.path is
cleaned of every folder holding a kagemusha_native, so only the search step
under test can find the module.  Tests that need the real built module skip
when it is absent, or fail when CI=true.
"""

import ast
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

MODULE = "kagemusha_native"

# Runs the loader in a clean interpreter and prints its status as JSON.
# argv: folder holding the kagemusha package, preferences path.
LOADER_SCRIPT = """
import dataclasses, json, os, sys
sys.path[:] = [p for p in sys.path
               if not (os.path.isdir(p) and any(n.startswith("kagemusha_native") for n in os.listdir(p)))]
sys.path.insert(0, sys.argv[1])
from kagemusha.core import native_loader
status = native_loader.load_native(preferences_path=sys.argv[2])
print(json.dumps(dataclasses.asdict(status)))
"""


@pytest.fixture(scope="session")
def repo_root():
    return Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def native_dir(repo_root):
    """build/python holding the real built module, or skip/fail."""
    directory = repo_root / "build" / "python"
    if not list(directory.glob(MODULE + "*.so")):
        _missing(f"the native module is not built ({directory}/{MODULE}*.so missing; run the CMake build)")
    return directory


@pytest.fixture(scope="session")
def native_version(native_dir):
    """__version__ of the real module, read without the add-on's loader."""
    code = f"import sys; sys.path.insert(0, {str(native_dir)!r}); import {MODULE}; print({MODULE}.__version__)"
    result = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, check=True)
    return result.stdout.strip()


@pytest.fixture
def addon_copy(repo_root, tmp_path):
    """The add-on outside the checkout, so the source-checkout step finds nothing."""
    target = tmp_path / "addons" / "kagemusha"
    shutil.copytree(repo_root / "addon" / "kagemusha", target, ignore=shutil.ignore_patterns("__pycache__", "_native"))
    return target


def _missing(reason):
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: required)")
    pytest.skip(reason)


def run_loader(package_parent, preferences_path="", native_path=None):
    env = {key: value for key, value in os.environ.items() if key not in ("KAGEMUSHA_NATIVE_PATH", "PYTHONPATH")}
    if native_path is not None:
        env["KAGEMUSHA_NATIVE_PATH"] = str(native_path)
    result = subprocess.run(
        [sys.executable, "-I", "-c", LOADER_SCRIPT, str(package_parent), str(preferences_path)],
        capture_output=True, text=True, env=env, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


# --- the real module ------------------------------------------------------


def test_finds_real_module_in_source_checkout(repo_root, native_version):
    status = run_loader(repo_root / "addon")
    assert status["ok"], status["message"]
    assert status["source"] == "source checkout"
    assert status["version"] == native_version
    assert Path(status["location"]).parent == repo_root / "build" / "python"
    assert status["build_info"] and "error" not in status["build_info"]
    assert all(isinstance(v, str) for v in status["build_info"].values())


def test_env_var_directory_wins_over_preferences(addon_copy, native_dir, native_version):
    status = run_loader(addon_copy.parent, preferences_path="/nonexistent", native_path=native_dir)
    assert status["ok"], status["message"]
    assert (status["source"], status["version"]) == ("KAGEMUSHA_NATIVE_PATH", native_version)


def test_preferences_path_is_used(addon_copy, native_dir, native_version):
    status = run_loader(addon_copy.parent, preferences_path=native_dir)
    assert status["ok"], status["message"]
    assert (status["source"], status["version"]) == ("preferences", native_version)


def test_packaged_zip_loads_its_bundled_module(repo_root, native_dir, native_version, tmp_path):
    run_packager(repo_root, tmp_path / "out")
    with zipfile.ZipFile(tmp_path / "out" / "kagemusha_addon.zip") as archive:
        archive.extractall(tmp_path / "installed")
    status = run_loader(tmp_path / "installed")
    assert status["ok"], status["message"]
    assert (status["source"], status["version"]) == ("bundled", native_version)


# --- failures: no real module needed ---------------------------------------


def test_missing_module_says_what_is_missing_and_what_to_do(addon_copy, tmp_path):
    bogus = tmp_path / "no-such-dir"
    status = run_loader(addon_copy.parent, native_path=bogus)
    assert not status["ok"]
    message = status["message"]
    assert f"The native module {MODULE} was not found" in message
    assert "`make build`" in message
    assert "Edit > Preferences > Add-ons > Kagemusha" in message
    assert str(bogus) in message and "does not exist" in message
    sources = [place["source"] for place in status["searched"]]
    assert sources == ["sys.path", "KAGEMUSHA_NATIVE_PATH", "bundled", "preferences", "source checkout"]


def test_module_built_for_other_python_gets_precise_message(addon_copy, tmp_path):
    other = f"{sys.version_info.major}{sys.version_info.minor + 1}"
    wrong = tmp_path / "native" / f"{MODULE}.cpython-{other}-x86_64-linux-gnu.so"
    wrong.parent.mkdir()
    wrong.write_bytes(b"")  # never loaded: only its name is inspected
    status = run_loader(addon_copy.parent, native_path=wrong.parent)
    assert not status["ok"]
    running = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert f"built for Python {other[0]}.{other[1:]}" in status["message"]
    assert f"runs Python {running}" in status["message"]
    assert sysconfig.get_config_var("EXT_SUFFIX") in status["message"]


def test_unusable_candidate_does_not_hide_a_good_one(addon_copy, native_dir, native_version, tmp_path):
    broken = tmp_path / "native" / (MODULE + sysconfig.get_config_var("EXT_SUFFIX"))
    broken.parent.mkdir()
    broken.write_bytes(b"not an ELF file")
    status = run_loader(addon_copy.parent, preferences_path=native_dir, native_path=broken.parent)
    assert status["ok"], status["message"]
    assert (status["source"], status["version"]) == ("preferences", native_version)
    outcomes = {place["source"]: place["outcome"] for place in status["searched"]}
    assert outcomes["KAGEMUSHA_NATIVE_PATH"] == "found but unusable"


def test_unloadable_module_is_reported_not_raised(addon_copy, tmp_path):
    broken = tmp_path / "native" / (MODULE + sysconfig.get_config_var("EXT_SUFFIX"))
    broken.parent.mkdir()
    broken.write_bytes(b"not an ELF file")
    status = run_loader(addon_copy.parent, native_path=broken.parent)
    assert not status["ok"]
    assert "could not be loaded" in status["message"] and str(broken) in status["message"]


# --- package hygiene ---------------------------------------------------------


def run_isolated(code, repo_root):
    """Run `code` in a fresh interpreter that sees only the add-on folder."""
    return subprocess.run(
        [sys.executable, "-I", "-c", code, str(repo_root / "addon")], capture_output=True, text=True
    )


def test_import_kagemusha_does_not_import_bpy(repo_root):
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import kagemusha, kagemusha.core.native_loader; "
        "assert 'bpy' not in sys.modules, 'bpy imported'; print(kagemusha.bl_info['name'])"
    )
    result = run_isolated(code, repo_root)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "Kagemusha"


def test_register_refuses_blender_older_than_3_4(repo_root):
    # A minimal bpy with only the version (no Blender needed) reaches the check.
    code = (
        "import sys, types; sys.path.insert(0, sys.argv[1]); "
        "sys.modules['bpy'] = types.SimpleNamespace(app=types.SimpleNamespace(version=(3, 3, 1), "
        "version_string='3.3.1')); import kagemusha\n"
        "try:\n    kagemusha.register()\nexcept RuntimeError as error:\n    print(error)"
    )
    result = run_isolated(code, repo_root)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "Kagemusha needs Blender 3.4.0 or newer; this is Blender 3.3.1."


def test_core_never_imports_bpy(repo_root):
    for path in (repo_root / "addon" / "kagemusha" / "core").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] == "bpy" for n in names), f"{path} imports bpy"


def test_bl_info_and_manifest(repo_root):
    addon = repo_root / "addon" / "kagemusha"
    bl_info = _bl_info(addon / "__init__.py")
    assert bl_info["name"] == "Kagemusha" and bl_info["category"] == "Animation"
    assert bl_info["blender"] == (3, 4, 0)
    assert bl_info["location"] == "3D Viewport > Sidebar > Kagemusha"
    manifest = tomllib.loads((addon / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert manifest["schema_version"] == "1.0.0" and manifest["id"] == "kagemusha"
    assert manifest["type"] == "add-on" and manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert manifest["permissions"]["files"] == "Read videos and write takes"
    assert manifest["version"] == ".".join(map(str, bl_info["version"]))


def test_packager_without_native_module(repo_root, tmp_path):
    out = tmp_path / "out"
    run_packager(repo_root, out, "--no-native")
    assert sorted(p.name for p in out.iterdir()) == ["kagemusha_addon.zip", "kagemusha_extension.zip"]
    umask = os.umask(0)
    os.umask(umask)
    assert (out / "kagemusha_addon.zip").stat().st_mode & 0o777 == 0o666 & ~umask
    addon_names = zipfile.ZipFile(out / "kagemusha_addon.zip").namelist()
    assert {"kagemusha/__init__.py", "kagemusha/blender_manifest.toml", "kagemusha/core/native_loader.py",
            "kagemusha/blender/panels.py"} <= set(addon_names)
    assert all(n.startswith("kagemusha/") for n in addon_names)
    assert not any("__pycache__" in n or n.endswith(".pyc") or "_native" in n for n in addon_names)
    extension = zipfile.ZipFile(out / "kagemusha_extension.zip")
    assert {"blender_manifest.toml", "__init__.py"} <= set(extension.namelist())
    manifest = tomllib.loads(extension.read("blender_manifest.toml").decode())
    assert "platforms" not in manifest  # pure Python without the .so


def test_packager_bundles_native_module_for_linux(repo_root, native_dir, tmp_path):
    run_packager(repo_root, tmp_path)
    extension = zipfile.ZipFile(tmp_path / "kagemusha_extension.zip")
    assert any(n.startswith(f"_native/{MODULE}") for n in extension.namelist())
    assert tomllib.loads(extension.read("blender_manifest.toml").decode())["platforms"] == ["linux-x64"]


def run_packager(repo_root, out_dir, *extra):
    result = subprocess.run(
        [sys.executable, str(repo_root / "tools" / "package_addon.py"), "--out-dir", str(out_dir), *extra],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def _bl_info(init_file):
    for node in ast.parse(init_file.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "bl_info":
            return ast.literal_eval(node.value)
    raise AssertionError("no bl_info")


def test_tracking_markers_name_the_frames_to_check():
    """Anchor, keys and restarts where the frames are flagged so, and one "lost" where each run of lost
    frames begins, in frame order (what the import puts on Blender's timeline)."""
    from kagemusha.core import double
    flags = {3: ["track_anchor", "init_manual"], 5: ["track_lost"], 6: ["track_lost"], 7: ["reinitialised"],
             9: ["track_key", "init_manual"], 11: ["track_lost"]}
    manifest = {"frames": [{"index": i, "quality": {"flags": flags.get(i, [])}} for i in range(12)]}
    assert double.tracking_markers(manifest) == [(3, "anchor"), (5, "lost"), (7, "restart"), (9, "key"), (11, "lost")]


def test_the_double_is_laid_over_the_background_in_linear_light(repo_root):
    """`render` mixes the double's edge with the background as light mixes (the sRGB curve undone,
    mixed, applied again), as a camera's pixel and Blender's compositor do; covered and empty pixels
    keep their own colours exactly."""
    import numpy as np

    sys.path.insert(0, str(repo_root / "addon"))
    from kagemusha.core import render

    white, black = np.full((1, 3, 3), 255, np.uint8), np.zeros((1, 3, 3), np.uint8)
    alpha = np.array([[[0.0], [0.5], [1.0]]], np.float32)
    mixed = render.over(white, alpha, black)[0, :, 0]
    # Half the light of white is sRGB 0.7354 (187.5), not the code values' mean 127.5.
    assert mixed[0] == 0 and mixed[2] == 255 and mixed[1] == 188, mixed
    codes = np.arange(256, dtype=np.uint8).reshape(1, 256, 1).repeat(3, axis=2)
    for a in (0.0, 1.0):  # no rounding drift on fully empty or fully covered pixels
        kept = render.over(codes, np.full((1, 256, 1), a, np.float32), codes[:, ::-1])
        assert (kept == (codes if a else codes[:, ::-1])).all()
