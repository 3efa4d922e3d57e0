"""What every panel of the "MoMo-PRT" sidebar tab shares: its place and the running job's box."""
from __future__ import annotations

from ..blender import compat

CATEGORY = "MoMo-PRT"


class SidebarPanel:
    """Mix-in: a panel of the MoMo-PRT tab in the 3D view's sidebar."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


def draw_job(layout, context, cancel_operator="momo_prt.cancel_job") -> bool:
    """Draw the running job's status, progress and Cancel; True if a job runs."""
    st = context.window_manager.momo_prt
    if not st.is_running:
        return False
    box = layout.box()
    box.label(text=st.status_text, icon="TIME")
    compat.draw_progress(box, st, "progress", f"{100 * st.progress:.0f} %")
    box.operator(cancel_operator, icon="CANCEL")
    return True
