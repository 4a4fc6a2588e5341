"""The SportsReg panels in the 3-D viewport's sidebar (N panel, "SportsReg" tab)."""

import bpy

__all__ = ["classes"]


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "SportsReg"


def worst_label(item):
    """A results row's worst error and its video frame t', as errors.csv numbers it
    (the scene frame, which the row jumps to, in a list saved before t' was kept)."""
    at = f"t'{item.worst_t}" if item.worst_t >= 0 else f"{item.worst_frame}"
    return f"{item.worst_deg:.0f}° @ {at}"


class SPORTSREG_UL_results(bpy.types.UIList):
    """Per-part error: mean and worst frame; selecting a row jumps to its worst frame."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index):
        row = layout.row(align=True)
        row.label(text=item.name, icon="BONE_DATA")
        row.label(text=f"{item.mean_deg:.1f}°")
        op = row.operator("sportsreg.jump_to_frame", text=worst_label(item), emboss=False)
        op.row = index


class SPORTSREG_PT_register(_Panel, bpy.types.Panel):
    bl_label = "Registration"
    bl_idname = "SPORTSREG_PT_register"

    def draw(self, context):
        s = context.scene.sportsreg
        layout = self.layout
        layout.use_property_split = True
        col = layout.column()
        col.prop(s, "reference")
        col.prop(s, "reference_action")
        col.prop(s, "reference_fps")
        col.prop(s, "body_shape")
        if s.body_shape == "FILE":
            col.prop(s, "body_file")
        col.operator("sportsreg.generate_capsule_body", icon="MESH_CAPSULE")
        col.separator()
        col.prop(s, "source")
        if s.source == "CLIP":
            col.prop(s, "clip")
            col.prop(s, "background")  # the masks need no background
        else:
            col.prop(s, "mask_dir")
        col.prop(s, "rotate")
        col.separator()
        col.prop(s, "camera_mode")
        if s.camera_mode == "OBJECT":
            col.prop(s, "camera")
        col.separator()
        col.prop(s, "boundaries")
        row = col.row(align=True)
        row.operator("sportsreg.detect_boundaries", icon="MARKER_HLT")
        col.prop(s, "free_order")
        col.prop(s, "preset")
        col.prop(s, "output_dir")
        col.prop(s, "criteria")
        layout.operator("sportsreg.register_video", icon="PLAY")


class SPORTSREG_PT_advanced(_Panel, bpy.types.Panel):
    bl_label = "Advanced"
    bl_parent_id = "SPORTSREG_PT_register"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.sportsreg
        layout = self.layout
        layout.use_property_split = True
        bp = layout.column()
        bp.enabled = s.preset == "CUSTOM"  # the presets set these
        for name in ("samples", "iterations", "lam", "candidates"):
            bp.prop(s, name)
        col = layout.column()
        for name in ("k", "beta", "slope_weight", "open_ends", "open_fraction", "overhang"):
            col.prop(s, name)
        order = layout.column()
        order.active = s.free_order  # they weigh Free Order's search only
        for name in ("jump_weight", "max_jump"):
            order.prop(s, name)
        col = layout.column()
        for name in ("alpha_deg", "boundary_joint", "smoothness", "deviation_smooth", "seed",
                     "workers"):
            col.prop(s, name)


class SPORTSREG_PT_results(_Panel, bpy.types.Panel):
    bl_label = "Results"
    bl_idname = "SPORTSREG_PT_results"

    def draw(self, context):
        s = context.scene.sportsreg
        layout = self.layout
        if s.results:
            layout.label(text=f"Mean error {s.mean_error_deg:.1f}°")
            if s.domain_name:
                layout.label(text=f"{s.domain_name}: {s.domain_error_deg:.1f}°")
            if s.order_text:
                layout.label(text=s.order_text)
        layout.template_list("SPORTSREG_UL_results", "", s, "results", s, "results_index",
                             rows=4)
        row = layout.row(align=True)
        row.operator("sportsreg.load_result", icon="FILE_FOLDER")
        row.operator("sportsreg.export_result", icon="EXPORT")
        layout.operator("sportsreg.mark_segments", icon="MARKER_HLT")
        layout.operator("sportsreg.export_overlay", icon="FILE_MOVIE")


classes = (SPORTSREG_UL_results, SPORTSREG_PT_register, SPORTSREG_PT_advanced,
           SPORTSREG_PT_results)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
