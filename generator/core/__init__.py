"""The core of the pipeline: load and check the mesh, voxelize it, cut it into a puzzle, verify it."""
