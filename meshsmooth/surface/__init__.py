"""Per-label surface extraction: marching cubes on a label's mask, to world millimetres."""

from meshsmooth.surface.extract import extract_surface, extract_surfaces

__all__ = ["extract_surface", "extract_surfaces"]
