"""Drawing of the native-module status, shared by the panel and preferences.

The error text is drawn into the UI itself (not only printed to the
console), wrapped to the region width because Blender labels do not wrap.
"""

import re
import textwrap

from . import operators

_CHAR_WIDTH_PX = 7  # rough width of one UI character at ui_scale 1.0
_NO_BREAK = "\u00a0"


def draw_status(layout, context, status):
    if status is None:
        layout.label(text="Native module not checked yet", icon="QUESTION")
        layout.operator(operators.KAGEMUSHA_OT_retry_native_load.bl_idname, icon="FILE_REFRESH")
    elif status.ok:
        layout.label(text=f"Native module {status.version}", icon="CHECKMARK")
        layout.label(text=f"Source: {status.source_label}")
    else:
        _draw_error_box(layout, context, status)


def _draw_error_box(layout, context, status):
    box = layout.box()
    box.alert = True
    # Short title: the default sidebar is narrow and truncates labels.
    box.label(text="No native module", icon="ERROR")
    column = box.column(align=True)
    for line in wrap_lines(status.message, _chars_per_line(context)):
        column.label(text=line)
    # Stacked, not side by side, so both button labels stay readable.
    buttons = box.column(align=True)
    buttons.operator(operators.KAGEMUSHA_OT_retry_native_load.bl_idname, icon="FILE_REFRESH")
    buttons.operator(operators.KAGEMUSHA_OT_show_diagnostics.bl_idname, icon="INFO")


def wrap_lines(text, width):
    # Keep `command spans` on one line: a no-break space is not whitespace
    # to textwrap, and is turned back into a space after wrapping.
    protected = re.sub(r"`[^`]*`", lambda span: span.group(0).replace(" ", _NO_BREAK), text)
    lines = textwrap.wrap(protected, width=width, break_long_words=True) or [""]
    return [line.replace(_NO_BREAK, " ") for line in lines]


def _chars_per_line(context):
    region = getattr(context, "region", None)
    if region is None:  # background mode or a context without a region
        return 40
    scale = context.preferences.system.ui_scale or 1.0
    return max(20, int(region.width / (_CHAR_WIDTH_PX * scale)) - 4)
