"""Piece colours shared by every picture, the viewer and the coloured exports.

Piece ``n`` (1-based, removal order) gets ``piece_colors(K)[n - 1]``. The first colour, the key's,
is a strong red; pictures also outline and label the key, so it stands out whatever the count. The
first 18 colours are a fixed list of well-separated hues and lightnesses (after Trubetskoy's "20
distinct colours", without white, black, grey and beige, which clash with the background, the edge
lines and the grey input mesh). Beyond that, candidates step by the golden angle in hue in OKLCh (a
perceptual space) at three alternating lightnesses, and a candidate is kept only when it is far
enough (OKLab distance) from every colour already chosen; the threshold relaxes when nothing fits.
Everything is deterministic.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

#: The fixed part of the palette as sRGB hex; index 0 is the key.
BASE_HEX: tuple[str, ...] = (
    "#e6194b",  # red (key)
    "#4363d8",  # blue
    "#ffe119",  # yellow
    "#3cb44b",  # green
    "#f58231",  # orange
    "#911eb4",  # purple
    "#42d4f4",  # cyan
    "#f032e6",  # magenta
    "#bfef45",  # lime
    "#469990",  # teal
    "#9a6324",  # brown
    "#fabed4",  # pink
    "#000075",  # navy
    "#808000",  # olive
    "#dcbeff",  # lavender
    "#800000",  # maroon
    "#aaffc3",  # mint
    "#ffd8b1",  # apricot
)

#: Colour of the key's outline and label in pictures (near black, distinct from every piece).
KEY_MARK = (0.05, 0.05, 0.05)
#: Neutral grey for the input mesh and other non-piece geometry.
NEUTRAL = (0.72, 0.72, 0.74)

_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def hex_to_rgb(value: str) -> tuple[float, float, float]:
    """``"#rrggbb"`` -> floats in [0, 1]."""
    value = value.lstrip("#")
    return tuple(int(value[i : i + 2], 16) / 255.0 for i in (0, 2, 4))  # type: ignore[return-value]


def rgb_to_hex(rgb: tuple[float, float, float]) -> str:
    """Floats in [0, 1] -> ``"#rrggbb"``."""
    return "#" + "".join(f"{int(round(min(max(c, 0.0), 1.0) * 255)):02x}" for c in rgb)


def _oklch_to_srgb(lightness: float, chroma: float, hue: float) -> tuple[float, float, float]:
    """OKLCh (hue in radians) -> gamma-encoded sRGB, clipped into the gamut by lowering chroma."""
    for _ in range(40):
        a, b = chroma * math.cos(hue), chroma * math.sin(hue)
        l_ = lightness + 0.3963377774 * a + 0.2158037573 * b
        m_ = lightness - 0.1055613458 * a - 0.0638541728 * b
        s_ = lightness - 0.0894841775 * a - 1.2914855480 * b
        l3, m3, s3 = l_**3, m_**3, s_**3
        linear = (
            4.0767416621 * l3 - 3.3077115913 * m3 + 0.2309699292 * s3,
            -1.2684380046 * l3 + 2.6097574011 * m3 - 0.3413193965 * s3,
            -0.0041960863 * l3 - 0.7034186147 * m3 + 1.7076147010 * s3,
        )
        if all(-1e-6 <= c <= 1.0 + 1e-6 for c in linear):
            break
        chroma *= 0.92
    return tuple(  # type: ignore[return-value]
        12.92 * c if c <= 0.0031308 else 1.055 * c ** (1 / 2.4) - 0.055
        for c in (min(max(c, 0.0), 1.0) for c in linear)
    )


def _srgb_to_oklab(rgb: tuple[float, float, float]) -> np.ndarray:
    """Gamma-encoded sRGB in [0, 1] -> OKLab (L, a, b)."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgb]
    l_ = 0.4122214708 * lin[0] + 0.5363325363 * lin[1] + 0.0514459929 * lin[2]
    m_ = 0.2119034982 * lin[0] + 0.6806995451 * lin[1] + 0.1073969566 * lin[2]
    s_ = 0.0883024619 * lin[0] + 0.2817188376 * lin[1] + 0.6299787005 * lin[2]
    l3, m3, s3 = (np.cbrt(v) for v in (l_, m_, s_))
    return np.array([
        0.2104542553 * l3 + 0.7936177850 * m3 - 0.0040720468 * s3,
        1.9779984951 * l3 - 2.4285922050 * m3 + 0.4505937099 * s3,
        0.0259040371 * l3 + 0.7827717662 * m3 - 0.8086757660 * s3,
    ])


def oklab_distance(c1: tuple[float, float, float], c2: tuple[float, float, float]) -> float:
    """Perceptual distance between two sRGB colours (about 0.02 is a just-noticeable difference)."""
    return float(np.linalg.norm(_srgb_to_oklab(c1) - _srgb_to_oklab(c2)))


def piece_colors(count: int) -> list[tuple[float, float, float]]:
    """``count`` distinct RGB colours (floats in [0, 1]); element 0 is the key's colour.

    The same ``count`` always gives the same list, and a longer list starts with the shorter one,
    so a piece keeps its colour whatever the piece count.
    """
    if count < 0:
        raise ValueError("count must be >= 0")
    return list(_palette(count))


@lru_cache(maxsize=16)
def _palette(count: int) -> tuple[tuple[float, float, float], ...]:
    colors = [hex_to_rgb(h) for h in BASE_HEX[:count]]
    if count <= len(BASE_HEX):
        return tuple(colors)
    labs = [_srgb_to_oklab(c) for c in colors]
    lightnesses = (0.72, 0.55, 0.85)
    threshold, n = 0.12, 0
    while len(colors) < count:
        tried = 0
        while True:
            hue = (1.0 + n * _GOLDEN_ANGLE) % (2.0 * math.pi)
            rgb = _oklch_to_srgb(lightnesses[n % 3], 0.16, hue)
            n += 1
            tried += 1
            lab = _srgb_to_oklab(rgb)
            if min(float(np.linalg.norm(lab - other)) for other in labs) >= threshold:
                break
            if tried >= 60:  # the space is crowded at this threshold: accept closer colours
                threshold *= 0.8
                tried = 0
        colors.append(rgb)
        labs.append(lab)
    return tuple(colors)


def piece_colors_uint8(count: int) -> np.ndarray:
    """The palette as an ``(count, 3)`` uint8 array (for images, PLY/3MF colours)."""
    return np.array([[int(round(c * 255)) for c in rgb] for rgb in piece_colors(count)], dtype=np.uint8).reshape(-1, 3)
