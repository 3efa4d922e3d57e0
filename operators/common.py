"""What the operators share: the active-face poll and the names of the data they create."""
from __future__ import annotations

from ..blender import compat, faces

# data blocks the operators create (looked up by these names)
BACKGROUND_IMAGE = "MoMo fit target"      # the fit's photo, behind the MoMo camera
SEGMENTATION_IMAGE = "MoMo segmentation"  # the last fit's occlusion segmentation over its photo
FACE_MASK_IMAGE = "MoMo face mask"        # the same as P(face) (grey) over the photo: Bake Photo Texture's
INSPECT_ATTRIBUTE = "inspect"             # colour attribute an inspect mode writes
INSPECT_MATERIAL = "MoMo inspect"         # unlit material that shows it
LANDMARK_COLLECTION = "MoMo landmarks"    # target / fitted landmark empties


def active_face(context):
    """The active object if it is a MoMo face; while a landmark point on the photo is active
    (being edited), the scene's face if it has exactly one; else None."""
    obj = context.active_object
    if faces.is_face(obj):
        return obj
    if obj is not None and obj.type == "EMPTY" and obj.momo_prt.landmark:
        found = [o for o in context.scene.objects if faces.is_face(o)]
        if len(found) == 1:
            return found[0]
    return None


def poll_active_face(cls, context, idle=True, needs_fit=False) -> bool:
    """Poll of an operator on the active face: a face is active (the tooltip says so if not),
    no job runs (``idle``), and it has a fit (``needs_fit``)."""
    obj = active_face(context)
    if obj is None:
        compat.set_poll_message(cls, "select a MoMo face (File > Import > Morphable Model)")
        return False
    if needs_fit and not obj.momo_prt.fit_rps:
        compat.set_poll_message(cls, "fit the face first (MoMo-PRT > Fit)")
        return False
    return not (idle and context.window_manager.momo_prt.is_running)
