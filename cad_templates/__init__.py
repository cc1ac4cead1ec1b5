"""The CAD templates the exporters fill (OpenSCAD and FreeCAD), shipped as package data."""
