"""Shared geometry: the paper's primitive shapes, the tray, exact ray casting (metres, world z up)."""

from datagen.geometry.primitives import (
    closed_form_volume,
    cylinder_surface,
    primitive_extents,
    primitive_mesh,
    primitive_table,
    scale_primitive,
)
from datagen.geometry.raycast import raycasting_scene
from datagen.geometry.tray import (
    BASE_HALF,
    BASE_THICKNESS,
    FLOOR_Z,
    WALL_ANGLE,
    WALL_HEIGHT,
    WALL_THICKNESS,
    WALL_TOP_Z,
    inside_tray,
    tray_boxes,
    tray_mesh,
)

__all__ = [
    "BASE_HALF",
    "BASE_THICKNESS",
    "FLOOR_Z",
    "WALL_ANGLE",
    "WALL_HEIGHT",
    "WALL_THICKNESS",
    "WALL_TOP_Z",
    "closed_form_volume",
    "cylinder_surface",
    "inside_tray",
    "primitive_extents",
    "primitive_mesh",
    "primitive_table",
    "raycasting_scene",
    "scale_primitive",
    "tray_boxes",
    "tray_mesh",
]
