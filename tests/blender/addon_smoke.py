"""Smoke test of the Kagemusha add-on inside a real Blender.

    BLENDER_USER_SCRIPTS=$TMP/scripts BLENDER_USER_CONFIG=$TMP/config \\
    blender -b --factory-startup --python-exit-code 1 \\
        --python tests/blender/addon_smoke.py -- ADDON [--expect-version V | --expect-missing]
        [--expect-source SOURCE]

ADDON is the zip from tools/package_addon.py (installed with
preferences.addon_install), or the source folder addon/kagemusha (symlinked
into the user add-ons, as a developer runs it from a checkout).

Prints "SMOKE PASS: ..." / "SMOKE FAIL: ..." per check and "SMOKE OK" at
the end; any failure raises, so --python-exit-code makes Blender exit 1.
The user scripts/config folders must be temporary ones (env vars above),
so nothing under ~/.config is touched.
"""

import argparse
import os
import sys
from pathlib import Path

import addon_utils
import bpy

ADDON = "kagemusha"
NATIVE = "kagemusha_native"
PANELS = ("KAGEMUSHA_PT_main", "KAGEMUSHA_PT_build_info")
OPERATORS = ("kagemusha.retry_native_load", "kagemusha.show_diagnostics")
CYCLES = 3

failures = []


def check(condition, what):
    print(f"SMOKE {'PASS' if condition else 'FAIL'}: {what}", flush=True)
    if not condition:
        failures.append(what)
    return condition


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    parser = argparse.ArgumentParser(prog="addon_smoke.py")
    parser.add_argument("addon", help="kagemusha_addon.zip or the addon/kagemusha folder")
    expect = parser.add_mutually_exclusive_group(required=True)
    expect.add_argument("--expect-version", help="kagemusha_native.__version__ to see")
    expect.add_argument("--expect-missing", action="store_true", help="the module must not load")
    parser.add_argument("--expect-source", help="search step that must find it, e.g. bundled")
    parser.add_argument("--preferences-path", help="set the add-on preference to this folder first")
    return parser.parse_args(argv)


def require_temporary_user_dirs():
    """Refuse to install anything into the real ~/.config/blender."""
    home_config = Path.home() / ".config"
    for var in ("BLENDER_USER_SCRIPTS", "BLENDER_USER_CONFIG"):
        value = os.environ.get(var, "")
        if not value or Path(value).resolve().is_relative_to(home_config.resolve()):
            raise SystemExit(f"SMOKE FAIL: set {var} to a temporary folder first")


def hide_other_native_copies():
    """Only the copy the add-on finds by itself may be loaded: drop sys.path
    entries holding a kagemusha_native and the override variable."""
    os.environ.pop("KAGEMUSHA_NATIVE_PATH", None)
    for entry in list(sys.path):
        if os.path.isdir(entry) and any(name.startswith(NATIVE) for name in os.listdir(entry)):
            sys.path.remove(entry)
            print(f"smoke: removed {entry} from sys.path")
    check(NATIVE not in sys.modules, f"{NATIVE} not imported before the add-on is enabled")


def install(addon_path):
    path = Path(addon_path).resolve()
    if path.is_dir():
        addons_dir = Path(bpy.utils.user_resource("SCRIPTS", path="addons", create=True))
        (addons_dir / ADDON).symlink_to(path, target_is_directory=True)
        bpy.utils.refresh_script_paths()
        check(True, f"linked source folder {path} into {addons_dir}")
    else:
        result = bpy.ops.preferences.addon_install(filepath=str(path))
        check(result == {"FINISHED"}, f"addon_install {path.name} -> {result}")


def operator_registered(idname):
    module, name = idname.split(".")
    try:
        getattr(getattr(bpy.ops, module), name).get_rna_type()
        return True
    except (AttributeError, KeyError):
        return False


def enable_and_check(round_no):
    result = bpy.ops.preferences.addon_enable(module=ADDON)
    check(result == {"FINISHED"}, f"[{round_no}] addon_enable -> {result}")
    check(addon_utils.check(ADDON) == (True, True), f"[{round_no}] add-on enabled and loaded")
    check(all(hasattr(bpy.types, name) for name in PANELS), f"[{round_no}] panels registered")
    check(all(operator_registered(op) for op in OPERATORS), f"[{round_no}] operators registered")
    check(hasattr(bpy.types.Scene, "kagemusha"), f"[{round_no}] Scene.kagemusha registered")


def disable_and_check(round_no):
    result = bpy.ops.preferences.addon_disable(module=ADDON)
    check(result == {"FINISHED"}, f"[{round_no}] addon_disable -> {result}")
    check(not any(hasattr(bpy.types, name) for name in PANELS), f"[{round_no}] panels unregistered")
    check(not any(operator_registered(op) for op in OPERATORS), f"[{round_no}] operators unregistered")
    check(not hasattr(bpy.types.Scene, "kagemusha"), f"[{round_no}] Scene.kagemusha removed")


def loader_status():
    return sys.modules[ADDON].core.native_loader.current_status()


def check_status(args):
    status = loader_status()
    print("smoke: status:", status)
    if args.expect_missing:
        check(status is not None and not status.ok, "loader status is not ok")
        check(NATIVE in status.message, f"status message names {NATIVE}: {status.message}")
        check("Preferences" in status.message, "status message says where to set the path")
        check(len(status.searched) >= 5, f"{len(status.searched)} places searched")
    else:
        check(status is not None and status.ok, f"loader status is ok: {status.message}")
        real = sys.modules.get(NATIVE)
        check(real is not None and status.version == real.__version__ == args.expect_version,
              f"status version {status.version} == {NATIVE}.__version__ == {args.expect_version}")
        check(bool(status.build_info) and "error" not in status.build_info,
              f"build_info: {status.build_info}")
    if args.expect_source:
        check(status.source == args.expect_source, f"found via {status.source!r}")


class RecordingLayout:
    """Stands in for UILayout in background mode, where no panel is drawn:
    records labels and operator buttons so the real draw() code is run."""

    def __init__(self, log):
        self.log = log
        self.alert = False

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text, icon))

    def operator(self, idname, text="", icon="NONE"):
        self.log.append(("operator", idname, icon))

    def prop(self, data, name, **_kwargs):
        self.log.append(("prop", name, ""))

    def box(self):
        return RecordingLayout(self.log)

    def column(self, align=False):
        return RecordingLayout(self.log)

    def row(self, align=False):
        return RecordingLayout(self.log)


def record_draw(ui_class):
    """Run ui_class.draw() against a RecordingLayout; returns the log."""
    log = []
    stand_in = type("RecordedUI", (), {"layout": RecordingLayout(log)})()
    ui_class.draw(stand_in, bpy.context)
    return log


def draw_panel(name):
    return record_draw(getattr(bpy.types, name))


def check_panel(args):
    log = draw_panel("KAGEMUSHA_PT_main")
    labels = " ".join(text for kind, text, _ in log if kind == "label")
    buttons = [idname for kind, idname, _ in log if kind == "operator"]
    print("smoke: panel draws:", log)
    if args.expect_missing:
        check("No native module" in labels, "panel shows the error box")
        check(NATIVE in labels, "panel shows the loader message")
        check(set(buttons) == set(OPERATORS), f"panel offers {buttons}")
        check(all(operator_registered(op) for op in buttons), "panel buttons are registered operators")
    else:
        check(args.expect_version in labels, f"panel shows version {args.expect_version}")
        check(f"Source: {loader_status().source_label}" in labels, "panel shows where it was found")
        check(bpy.types.KAGEMUSHA_PT_build_info.poll(bpy.context), "build info sub-panel is shown")
        info = " ".join(text for _, text, _ in draw_panel("KAGEMUSHA_PT_build_info"))
        check(all(key in info for key in loader_status().build_info), f"build info panel: {info}")
        for panel in ("KAGEMUSHA_PT_capture", "KAGEMUSHA_PT_initial_pose", "KAGEMUSHA_PT_motion"):
            buttons = [idname for kind, idname, _ in draw_panel(panel) if kind == "operator"]
            check(buttons and all(operator_registered(op) for op in buttons), f"{panel} buttons {buttons} registered")


def set_preferences_path(path):
    """As a user would in Edit > Preferences: the update callback reloads."""
    preferences = bpy.context.preferences.addons[ADDON].preferences
    preferences.native_path = path
    check(preferences.native_path == path, f"preferences path set to {path}")
    log = record_draw(type(preferences))
    check(("prop", "native_path", "") in log, "preferences draw the native path field")


def check_operators():
    check(bpy.ops.kagemusha.retry_native_load() == {"FINISHED"}, "Retry operator runs")
    check(bpy.ops.kagemusha.show_diagnostics() == {"FINISHED"}, "Show diagnostics operator runs")


def main():
    args = parse_args()
    require_temporary_user_dirs()
    hide_other_native_copies()
    install(args.addon)
    enable_and_check(0)
    if args.preferences_path:
        set_preferences_path(args.preferences_path)
    check_status(args)
    check_panel(args)
    check_operators()
    for round_no in range(1, CYCLES + 1):
        disable_and_check(round_no)
        enable_and_check(round_no)
        check_status(args)
    if failures:
        raise RuntimeError(f"{len(failures)} smoke check(s) failed: {failures}")
    print("SMOKE OK", flush=True)


main()
