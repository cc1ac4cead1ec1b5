"""Data files shipped with the package: the puzzle.json schema and the viewer's scripts."""
