"""How each terrain type looks: the photo or procedural texture it is drawn from, its scale, tint and
contrast (a table of data, read by the config check, the terrain world and the renderer)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TerrainLook:
    """Appearance of one terrain type: a texture image, tiled at ``scale`` metres, tinted and contrasted."""

    photo: str  # a scikit-image data photo (grass, gravel, brick) or a procedural texture (tiles, planks)
    scale: float  # metres per photo width (first layer)
    tint: tuple  # linear albedo (r, g, b)
    contrast: float  # 1: the photo's own contrast; 0: flat colour
    rotate: bool = False  # transpose the photo (fibres across instead of along)
    macro: float = 0.12  # amplitude of the low-frequency albedo variation


TERRAIN_LOOKS = {
    "gravel": TerrainLook("gravel", 0.35, (0.30, 0.27, 0.23), 1.0),
    "grass": TerrainLook("grass", 0.45, (0.10, 0.20, 0.05), 0.9, macro=0.18),
    "asphalt": TerrainLook("gravel", 0.12, (0.085, 0.085, 0.09), 0.35, macro=0.06),
    "woodchip": TerrainLook("grass", 0.30, (0.30, 0.19, 0.10), 1.0, rotate=True),
    "granulated_asphalt": TerrainLook("gravel", 0.20, (0.15, 0.15, 0.15), 0.7, macro=0.08),
    "tiles": TerrainLook("tiles", 0.60, (0.36, 0.31, 0.27), 1.0, macro=0.05),
    "wood": TerrainLook("planks", 0.60, (0.30, 0.19, 0.10), 1.0, macro=0.08),
    "stones": TerrainLook("gravel", 0.90, (0.27, 0.26, 0.25), 1.0, macro=0.10),
}
STONE_LOOK = TerrainLook("gravel", 0.25, (0.33, 0.31, 0.29), 0.4)
ROOT_LOOK = TerrainLook("grass", 0.12, (0.26, 0.16, 0.09), 0.5, rotate=True)
