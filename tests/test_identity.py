"""Piece identity (issue 20): colours neighbours can tell apart, the key tag on the key, labels that do not
overlap, piece numbers and a refitting camera in the viewer, axis triads.

Colour distances are checked with CIEDE2000 (CIE 2000 colour difference, computed here from CIELAB, not with
the palette's own OKLab code): about 1 is a just-noticeable difference, above 10 colours read as different.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
from identity_fixtures import voronoi_labels

from interlock.show.palette import assign_colors, contact_pairs, piece_colors, puzzle_colors

#: Face-neighbours must differ by at least this CIEDE2000 (measured: 17.5 to 20 on the partitions below,
#: where the palette in piece order gives 8 to 11).
NEIGHBOUR_DE2000 = 15.0
#: Any two pieces must differ by at least this much (measured: 7.7 at 70 pieces).
ANY_PAIR_DE2000 = 6.0


def cielab(rgb) -> np.ndarray:
    """sRGB (gamma-encoded, 0..1) -> CIELAB under D65."""
    rgb = np.asarray(rgb, dtype=float).reshape(-1, 3)
    linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    to_xyz = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                       [0.0193339, 0.1191920, 0.9503041]])
    xyz = linear @ to_xyz.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])], axis=1)


def ciede2000(lab1: np.ndarray, lab2: np.ndarray) -> np.ndarray:
    """CIEDE2000 between rows of two (n, 3) CIELAB arrays (Sharma, Wu, Dalal 2005)."""
    l1, a1, b1 = np.asarray(lab1, dtype=float).T
    l2, a2, b2 = np.asarray(lab2, dtype=float).T
    c_mean = (np.hypot(a1, b1) + np.hypot(a2, b2)) / 2
    g = 0.5 * (1 - np.sqrt(c_mean**7 / (c_mean**7 + 25.0**7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1 = np.degrees(np.arctan2(b1, a1p)) % 360
    h2 = np.degrees(np.arctan2(b2, a2p)) % 360
    dh = h2 - h1
    dh = np.where(dh > 180, dh - 360, np.where(dh < -180, dh + 360, dh))
    dh = np.where(c1p * c2p == 0, 0.0, dh)
    d_l, d_c = l2 - l1, c2p - c1p
    d_h = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh / 2))
    l_mean, cp_mean = (l1 + l2) / 2, (c1p + c2p) / 2
    h_sum = h1 + h2
    h_mean = np.where(np.abs(h1 - h2) > 180, np.where(h_sum < 360, (h_sum + 360) / 2, (h_sum - 360) / 2), h_sum / 2)
    h_mean = np.where(c1p * c2p == 0, h_sum, h_mean)
    t = (1 - 0.17 * np.cos(np.radians(h_mean - 30)) + 0.24 * np.cos(np.radians(2 * h_mean))
         + 0.32 * np.cos(np.radians(3 * h_mean + 6)) - 0.20 * np.cos(np.radians(4 * h_mean - 63)))
    rotation = 30 * np.exp(-(((h_mean - 275) / 25) ** 2))
    r_c = 2 * np.sqrt(cp_mean**7 / (cp_mean**7 + 25.0**7))
    s_l = 1 + 0.015 * (l_mean - 50) ** 2 / np.sqrt(20 + (l_mean - 50) ** 2)
    s_c, s_h = 1 + 0.045 * cp_mean, 1 + 0.015 * cp_mean * t
    r_t = -np.sin(np.radians(2 * rotation)) * r_c
    return np.sqrt((d_l / s_l) ** 2 + (d_c / s_c) ** 2 + (d_h / s_h) ** 2 + r_t * (d_c / s_c) * (d_h / s_h))


def test_ciede2000_matches_published_pairs():
    # Sharma, Wu, Dalal (2005), table 1, pairs 1, 2, 7, 8 and 18
    first = np.array([[50, 2.6772, -79.7751], [50, 3.1571, -77.2803], [50, 0, 0], [50, -1, 2],
                      [60.2574, -34.0099, 36.2677]])
    second = np.array([[50, 0, -82.7485], [50, 0, -82.7485], [50, -1, 2], [50, 0, 0], [60.4626, -34.1751, 39.4387]])
    assert ciede2000(first, second) == pytest.approx([2.0425, 2.8615, 2.3669, 2.3669, 1.2644], abs=1e-4)


def neighbour_differences(labels: np.ndarray, colors) -> np.ndarray:
    pairs = contact_pairs(labels)
    lab = cielab(colors)
    return ciede2000(lab[pairs[:, 0] - 1], lab[pairs[:, 1] - 1])


def test_contact_pairs_are_the_face_neighbours():
    labels = np.zeros((3, 2, 1), dtype=np.int32)
    labels[0, 0, 0], labels[1, 0, 0], labels[2, 0, 0] = 1, 2, 3  # a row 1-2-3
    labels[0, 1, 0], labels[2, 1, 0] = 4, 4  # 4 under 1 and under 3, an empty cell under 2
    labels[1, 1, 0] = 0
    assert contact_pairs(labels).tolist() == [[1, 2], [1, 4], [2, 3], [3, 4]]
    diagonal = np.array([[[1], [0]], [[0], [2]]], dtype=np.int32)  # touching along an edge only
    assert contact_pairs(diagonal).tolist() == []


@pytest.mark.parametrize("size, count, seed", [(10, 40, 1), (12, 45, 7), (13, 60, 3), (14, 70, 2)])
def test_face_neighbours_get_far_apart_colours(size, count, seed):
    labels = voronoi_labels(size, count, seed)
    colors = puzzle_colors(labels, key=1)
    assert len(colors) == count and len(set(colors)) == count  # every piece its own colour
    assert sorted(colors) == sorted(piece_colors(count))  # a permutation of the palette
    assert colors[0] == piece_colors(count)[0]  # the key keeps the red
    assert neighbour_differences(labels, colors).min() > NEIGHBOUR_DE2000
    # the palette in piece order does not manage it: the threshold tests the assignment
    assert neighbour_differences(labels, piece_colors(count)).min() < NEIGHBOUR_DE2000
    lab = cielab(colors)
    pairs = np.array(list(combinations(range(count), 2)))
    assert ciede2000(lab[pairs[:, 0]], lab[pairs[:, 1]]).min() > ANY_PAIR_DE2000


def test_colouring_is_deterministic_and_keeps_the_key_red():
    labels = voronoi_labels(12, 45, 7)
    assert puzzle_colors(labels, key=1) == puzzle_colors(labels.copy(), key=1)
    # the key is whichever piece the puzzle names
    colors = puzzle_colors(labels, key=5)
    assert colors[4] == piece_colors(45)[0] and len(set(colors)) == 45
    assert neighbour_differences(labels, colors).min() > NEIGHBOUR_DE2000


def test_palette_stays_spread_for_many_pieces():
    # closest pair measured: 7.9 at 60 colours, 3.7 at 120 (golden-angle hues gave 4.0 and 2.6)
    pairs = np.array(list(combinations(range(60), 2)))
    lab = cielab(piece_colors(60))
    assert ciede2000(lab[pairs[:, 0]], lab[pairs[:, 1]]).min() > 6.0
    lab = cielab(piece_colors(120))
    pairs = np.array(list(combinations(range(120), 2)))
    assert ciede2000(lab[pairs[:, 0]], lab[pairs[:, 1]]).min() > 3.0
    white, black = cielab([(1.0, 1.0, 1.0)]), cielab([(0.0, 0.0, 0.0)])
    assert ciede2000(lab, np.repeat(white, 120, axis=0)).min() > 8.0  # never lost on the background
    assert ciede2000(lab, np.repeat(black, 120, axis=0)).min() > 8.0  # nor on the outlines


def test_assign_colors_checks_its_input():
    assert assign_colors(0, []) == ()
    assert assign_colors(1, []) == (piece_colors(1)[0],)
    with pytest.raises(ValueError, match="outside"):
        assign_colors(3, [(1, 4)])
    with pytest.raises(ValueError, match="key"):
        assign_colors(3, [(1, 2)], key=4)
