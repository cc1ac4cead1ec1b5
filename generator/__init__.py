"""Interlock: from a triangle mesh to a verified, printable recursive interlocking puzzle.

Use from Python::

    import interlock
    result = interlock.make("bunny.stl", pieces=10, voxels=12, size=120)  # computes, writes nothing
    result.write("outputs/bunny")                                        # STL, STEP, 3MF, SCAD, FreeCAD, pictures
    assert interlock.verify("outputs/bunny").ok
    puzzle = interlock.load("outputs/bunny")

See :func:`make`, :class:`Result`, :func:`verify`, :func:`load` and the errors in :mod:`interlock.errors`.
"""

__version__ = "0.1.0"

_EXPORTS = {
    "Report": "api", "Result": "api", "load": "api", "make": "api", "verify": "api",
    "BadInputError": "errors", "InterlockError": "errors", "OutputError": "errors", "UnreachableError": "errors",
    "DisassemblyStep": "puzzle", "Puzzle": "puzzle", "VoxelGrid": "puzzle",
}
__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    """Import the API on first use, so ``interlock --help`` does not load numpy, trimesh or OCP."""
    if name in _EXPORTS:
        import importlib

        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
