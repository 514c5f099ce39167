"""Sidebar panels: 3D Viewport > Sidebar (N) > Kagemusha."""

import bpy

from ..core import native_loader
from . import status_ui


class _KagemushaSidebar:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Kagemusha"


class _NeedsNative(_KagemushaSidebar):
    """Sub-panels shown only once the native module has loaded."""

    @classmethod
    def poll(cls, context):
        status = native_loader.current_status()
        return status is not None and status.ok


class KAGEMUSHA_PT_main(_KagemushaSidebar, bpy.types.Panel):
    bl_idname = "KAGEMUSHA_PT_main"
    bl_label = "Kagemusha"

    def draw(self, context):
        status_ui.draw_status(self.layout, context, native_loader.current_status())


class KAGEMUSHA_PT_build_info(_NeedsNative, bpy.types.Panel):
    bl_idname = "KAGEMUSHA_PT_build_info"
    bl_label = "Build Info"
    bl_parent_id = KAGEMUSHA_PT_main.bl_idname
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        status = native_loader.current_status()
        column = self.layout.column(align=True)
        for key, value in sorted(status.build_info.items()):
            column.label(text=f"{key}: {value}")
        column.label(text=f"file: {status.location}")


class KAGEMUSHA_PT_capture(_NeedsNative, bpy.types.Panel):
    bl_idname = "KAGEMUSHA_PT_capture"
    bl_label = "Capture"
    bl_parent_id = KAGEMUSHA_PT_main.bl_idname

    def draw(self, context):
        settings = context.scene.kagemusha
        layout = self.layout
        layout.prop(settings, "video_path")
        layout.prop(settings, "calibration_path")
        row = layout.row(align=True)
        row.prop(settings, "camera_name")
        row.prop(settings, "frames")
        layout.prop(settings, "clean_plate_path")
        layout.prop(settings, "mask_mode")
        row = layout.row(align=True)
        row.prop(settings, "smoothing")
        row.prop(settings, "pose_prior")
        row = layout.row(align=True)
        row.prop(settings, "use_keypoints")
        row.prop(settings, "fit_surface")
        layout.prop(settings, "take_dir")
        layout.operator("kagemusha.capture", icon="RENDER_ANIMATION")
        row = layout.row(align=True)
        row.prop(settings, "use_frame_textures")
        row.prop(settings, "use_frame_surfaces")
        layout.prop(settings, "camera_backdrop")
        layout.operator("kagemusha.import_take", icon="OUTLINER_OB_ARMATURE")
        layout.operator("kagemusha.add_view_camera", icon="VIEW_CAMERA")


class KAGEMUSHA_PT_initial_pose(_NeedsNative, bpy.types.Panel):
    bl_idname = "KAGEMUSHA_PT_initial_pose"
    bl_label = "Initial Pose"
    bl_parent_id = KAGEMUSHA_PT_main.bl_idname

    def draw(self, context):
        layout = self.layout
        layout.prop(context.scene.kagemusha, "take_dir")
        column = layout.column(align=True)
        column.operator("kagemusha.add_body_model", icon="ARMATURE_DATA")
        column.operator("kagemusha.use_initial_pose", icon="CHECKMARK")
        layout.label(text="Pose the body model over the video, then use it.", icon="INFO")
        layout.label(text="More frames posed so become keys the track passes through.")


class KAGEMUSHA_PT_motion(_NeedsNative, bpy.types.Panel):
    bl_idname = "KAGEMUSHA_PT_motion"
    bl_label = "Change the Motion"
    bl_parent_id = KAGEMUSHA_PT_main.bl_idname

    def draw(self, context):
        settings = context.scene.kagemusha
        layout = self.layout
        box = layout.box()
        box.label(text="Pose edit", icon="POSE_HLT")
        box.prop(settings, "edit_file")
        column = box.column(align=True)
        column.enabled = not settings.edit_file
        column.prop(settings, "edit_pose")
        row = column.row(align=True)
        row.prop(settings, "edit_first")
        row.prop(settings, "edit_last")
        row = column.row(align=True)
        row.prop(settings, "edit_blend_frames")
        row.prop(settings, "edit_weight")
        box.operator("kagemusha.apply_edits", icon="NLA")
        box = layout.box()
        box.label(text="Another person's motion", icon="ARMATURE_DATA")
        box.prop(settings, "bvh_path")
        box.prop(settings, "mapping_path")
        box.prop(settings, "in_place")
        box.operator("kagemusha.retarget_bvh", icon="IMPORT")
        box = layout.box()
        box.label(text="Physics", icon="PHYSICS")
        row = box.row(align=True)
        row.prop(settings, "load_kg")
        row.prop(settings, "load_site", text="")
        row = box.row(align=True)
        row.prop(settings, "mass_part")
        row.prop(settings, "mass_kg")
        box.prop(settings, "speed")
        box.operator("kagemusha.simulate", icon="FORCE_FORCE")


CLASSES = (KAGEMUSHA_PT_main, KAGEMUSHA_PT_build_info, KAGEMUSHA_PT_capture, KAGEMUSHA_PT_initial_pose,
           KAGEMUSHA_PT_motion)
