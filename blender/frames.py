"""The frames between the reference's world and Blender's, for the face and the camera objects.

The reference world (mm, +y up, camera looking down −z) maps to Blender (metres, +z up) by
C = S(0.001)·Rx(+90°) — the conversion the face objects use: a face object's matrix is
C·M_pose, the camera's Rx·[R_v | t_v] with the translation in metres (Blender cameras also look
down their local −z, +y up). The principal point (NDC) and the reference's pixel sampling
(pixel i at window coordinate i, half a pixel off Blender's pixel centres) are the camera shift.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.render import projection
from ..core.render.params import RenderParameter
from .faces import MM_TO_BLENDER_UNITS

WORLD_ROTATION = projection.rot_x(math.pi / 2)      # reference world → Blender world


def face_matrix(pose) -> np.ndarray:
    """4×4 Blender world matrix of a face object for a pose (model mm → Blender m)."""
    C = np.eye(4)
    C[:3, :3] = MM_TO_BLENDER_UNITS * WORLD_ROTATION
    return C @ projection.model_to_world(pose)


def camera_matrix(view) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = WORLD_ROTATION @ projection.view_rotation(view)
    M[:3, 3] = MM_TO_BLENDER_UNITS * (WORLD_ROTATION @ np.asarray(view.translation))
    return M


def camera_shift(params: RenderParameter):
    """Blender shift_x/shift_y: principal point plus the half-pixel sampling offset."""
    W, H = params.image_size.width, params.image_size.height
    M = max(W, H)
    px, py = params.camera.principal_point
    return -px * W / (2 * M) - 0.5 / M, -py * H / (2 * M) + 0.5 / M
