"""Operators of the Kagemusha panel."""

import bpy

from ..core import native_loader


def _redraw_ui(context):
    # The status lives in Python, not in RNA, so Blender does not know the
    # panels are stale; tag every area of the window for redraw.
    screen = getattr(context, "screen", None)
    for area in screen.areas if screen else ():
        area.tag_redraw()


class KAGEMUSHA_OT_retry_native_load(bpy.types.Operator):
    bl_idname = "kagemusha.retry_native_load"
    bl_label = "Retry"
    bl_description = "Search for the native module kagemusha_native again"

    def execute(self, context):
        from . import preferences  # late: preferences -> status_ui -> operators is a cycle

        status = preferences.reload_native(context)
        self.report({"INFO"} if status.ok else {"WARNING"}, status.message)
        _redraw_ui(context)
        return {"FINISHED"}


class KAGEMUSHA_OT_show_diagnostics(bpy.types.Operator):
    bl_idname = "kagemusha.show_diagnostics"
    bl_label = "Show Diagnostics"
    bl_description = "Report where the native module was searched for and what was found"

    def execute(self, context):
        lines = _diagnostic_lines()
        for line in lines:
            self.report({"INFO"}, line)
        print("Kagemusha diagnostics:\n  " + "\n  ".join(lines))
        return {"FINISHED"}

    def invoke(self, context, event):
        # Clicked in the UI: also show the lines in a popup, since reports
        # only flash by in the status bar. Scripts call execute() directly.
        result = self.execute(context)
        if not bpy.app.background:
            _show_popup(context, _diagnostic_lines())
        return result


def _diagnostic_lines():
    status = native_loader.current_status()
    return status.diagnostics() if status else ["The native module was not searched yet."]


def _show_popup(context, lines):
    def draw(menu, _context):
        for line in lines:
            menu.layout.label(text=line)

    context.window_manager.popup_menu(draw, title="Kagemusha diagnostics", icon="INFO")


CLASSES = (KAGEMUSHA_OT_retry_native_load, KAGEMUSHA_OT_show_diagnostics)
