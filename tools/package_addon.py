#!/usr/bin/python3
"""Package the Blender add-on into installable zips.

    /usr/bin/python3 tools/package_addon.py [--no-native] [--out-dir DIR]

Writes two zips (atomically: a temporary file, then os.replace):

* ``kagemusha_addon.zip`` - legacy add-on layout, ``kagemusha/__init__.py``
  at the top; for Edit > Preferences > Add-ons > Install on Blender 3.4+.
* ``kagemusha_extension.zip`` - extension layout, ``blender_manifest.toml``
  at the top of the zip as Blender 4.2+ expects; for Get Extensions >
  Install from Disk.

The native module built at ``build/python/kagemusha_native*.so`` is copied
into ``kagemusha/_native/`` when it exists (or is left out with --no-native).
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Iterator, List, Tuple

REPO_ROOT = Path(__file__).resolve().parent.parent
ADDON_DIR = REPO_ROOT / "addon" / "kagemusha"
NATIVE_GLOB = "kagemusha_native*.so"
MANIFEST = "blender_manifest.toml"
# Junk that must never ship: byte code, editor leftovers, a hand-filled _native/.
SKIPPED_DIRS = {"__pycache__", "_native"}
SKIPPED_SUFFIXES = (".pyc", ".pyo", ".orig", ".rej", "~")


def main(argv: List[str]) -> int:
    args = _parse_args(argv)
    try:
        _check_versions_match(ADDON_DIR)
    except ValueError as error:
        print(f"package_addon: {error}", file=sys.stderr)
        return 1
    natives = [] if args.no_native else sorted(Path(args.native_dir).glob(NATIVE_GLOB))
    if not natives and not args.no_native:
        print(f"package_addon: no {NATIVE_GLOB} in {args.native_dir}; packaging without it")
    files = list(_addon_files(ADDON_DIR)) + [(path, f"_native/{path.name}") for path in natives]
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    addon_zip = out_dir / "kagemusha_addon.zip"
    extension_zip = out_dir / "kagemusha_extension.zip"
    _write_zip_atomically(addon_zip, [(src, f"kagemusha/{arc}") for src, arc in files], bool(natives))
    _write_zip_atomically(extension_zip, files, bool(natives))
    for path in (addon_zip, extension_zip):
        print(f"wrote {path} ({len(files)} files, native module {'included' if natives else 'absent'})")
    return 0


def _parse_args(argv: List[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default=str(REPO_ROOT / "build"), help="where the zips go")
    parser.add_argument(
        "--native-dir", default=str(REPO_ROOT / "build" / "python"), help="where the built module is"
    )
    parser.add_argument("--no-native", action="store_true", help="leave the native module out")
    return parser.parse_args(argv)


def _addon_files(addon_dir: Path) -> Iterator[Tuple[Path, str]]:
    """(source file, path inside the add-on folder), sorted for stable zips."""
    for root, dirs, names in os.walk(addon_dir):
        dirs[:] = sorted(d for d in dirs if d not in SKIPPED_DIRS and not d.startswith("."))
        for name in sorted(names):
            if name.endswith(SKIPPED_SUFFIXES) or name.startswith("."):
                continue
            path = Path(root) / name
            yield path, path.relative_to(addon_dir).as_posix()


def _write_zip_atomically(target: Path, entries, has_native: bool) -> None:
    """Write to a temporary file in the same folder, then rename over target,
    so a reader (or an interrupted run) never sees half a zip."""
    handle, tmp_name = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    os.close(handle)
    try:
        with zipfile.ZipFile(tmp_name, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for source, arcname in entries:
                if arcname.endswith(MANIFEST):
                    archive.writestr(arcname, _manifest_text(source, has_native))
                else:
                    archive.write(source, arcname)
        os.chmod(tmp_name, 0o666 & ~_current_umask())  # mkstemp makes it 0600
        os.replace(tmp_name, target)
    except BaseException:
        os.unlink(tmp_name)
        raise


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _manifest_text(source: Path, has_native: bool) -> str:
    """The manifest, limited to Linux x64 when it ships a compiled .so
    (Blender 4.2 refuses an extension whose platforms do not match)."""
    text = source.read_text(encoding="utf-8")
    if not has_native or re.search(r"^platforms\s*=", text, re.MULTILINE):
        return text
    # Top-level keys must come before the first [table] in TOML.
    table = re.search(r"^\[", text, re.MULTILINE)
    cut = table.start() if table else len(text)
    return text[:cut] + 'platforms = ["linux-x64"]\n\n' + text[cut:]


def _check_versions_match(addon_dir: Path) -> None:
    """bl_info (Blender 3.4) and the manifest (4.2+) must agree on the version."""
    bl_version = ".".join(str(part) for part in _bl_info(addon_dir / "__init__.py")["version"])
    manifest = (addon_dir / MANIFEST).read_text(encoding="utf-8")
    match = re.search(r'^version\s*=\s*"([^"]+)"', manifest, re.MULTILINE)
    manifest_version = match.group(1) if match else "<missing>"
    if manifest_version != bl_version:
        raise ValueError(f"bl_info version {bl_version} != {MANIFEST} version {manifest_version}")


def _bl_info(init_file: Path) -> dict:
    """bl_info read without importing the add-on (its register() needs bpy)."""
    tree = ast.parse(init_file.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "bl_info" for t in node.targets):
            return ast.literal_eval(node.value)
    raise ValueError(f"no bl_info in {init_file}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
