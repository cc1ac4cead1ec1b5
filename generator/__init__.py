"""Interlock: from a triangle mesh to a verified, printable recursive interlocking puzzle."""

__version__ = "0.1.0"
