"""Showing a puzzle: palette, pictures, the 3D viewer and the report."""
