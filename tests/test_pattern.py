"""Pattern: prefiltered coverage against numerical integration, codes, reflectance."""

import itertools

import numpy as np
import pytest

from gridvision import pattern
from gridvision.rig import CodingSpec, GridSpec


@pytest.mark.parametrize("profile", ["box", "gaussian"])
@pytest.mark.parametrize("h, s", [(0.2, 0.05), (0.05, 0.2), (0.175, 0.175), (0.3, 0.01)])
def test_ink_coverage_is_mean_over_footprint(profile, h, s):
    d = np.linspace(-1.0, 1.0, 81)
    x = np.linspace(-s, s, 20001)
    if profile == "box":
        ink = (np.abs(d[:, None] + x[None]) <= h).astype(float)
    else:
        sigma = 2 * h / 2.3548
        ink = np.exp(-0.5 * ((d[:, None] + x[None]) / sigma) ** 2)
    ref = ink.mean(axis=1)
    got = pattern.ink_coverage(d, h, s, profile)
    assert np.abs(got - ref).max() < 2e-3


@pytest.mark.parametrize("k, n", [(2, 3), (3, 4), (4, 2)])
def test_de_bruijn_every_word_once(k, n):
    seq = pattern.de_bruijn(k, n)
    assert len(seq) == k**n
    words = {tuple(np.roll(seq, -i)[:n]) for i in range(len(seq))}
    assert words == set(itertools.product(range(k), repeat=n))


def test_line_table_codes():
    g = GridSpec(coding=CodingSpec(kind="grey", levels=3, window=4))
    t = pattern.line_table(g)
    # every window of 4 consecutive beta lines is unique (absolute identification)
    n = g.n_beta_lines
    words = [tuple(t.beta_code[(j + np.arange(4)) % n]) for j in range(n - 3)]
    assert len(set(words)) == len(words)
    assert set(np.round(t.beta_reflectance, 6)) <= set(np.round(np.linspace(0.1, 0.35, 3), 6))
    cf = pattern.line_table(GridSpec(coding=CodingSpec(kind="coarse_fine", every=3)))
    assert np.allclose(cf.beta_half_width_mm[::3], 0.35)        # bold every third line
    assert np.allclose(cf.beta_half_width_mm[1::3], 0.175)
    assert pattern.line_table(GridSpec()).uniform


def test_reflectance_on_and_off_lines():
    g = GridSpec()
    R1 = 50.0
    da = np.deg2rad(5.0)
    tiny = np.float64(1e-4)
    # on an alpha-line, far from beta-lines: ink; mid-cell: bare surface
    assert np.isclose(pattern.reflectance(np.array(18 * da), np.array(0.5 * da), tiny, g, R1), 0.1)
    assert np.isclose(pattern.reflectance(np.array(18.5 * da), np.array(0.5 * da), tiny, g, R1), 0.9)
    # the line's edge: half a width from its centre along the surface
    a_edge = 18 * da + (0.175 / R1)
    assert np.isclose(pattern.reflectance(np.array(a_edge), np.array(0.5 * da), np.float64(0.01),
                                          g, R1), 0.5, atol=1e-3)
    # a beta-line's physical width is constant: its angular half-width grows as 1 / sin(alpha)
    a_mid = np.deg2rad(32.5)
    edge_b = 0.175 / (R1 * np.sin(a_mid))
    assert np.isclose(pattern.reflectance(np.array(a_mid), np.array(2 * da + edge_b),
                                          np.float64(0.01), g, R1), 0.5, atol=1e-3)


def test_node_angles_count():
    g = GridSpec(d_alpha_deg=10, d_beta_deg=30)
    a, b, k, j = pattern.node_angles(g)
    assert len(a) == 17 * 12 and k.min() == 1 and k.max() == 17 and j.max() == 11


def test_export_pattern(tmp_path):
    import cv2

    from gridvision.rig import preset

    paths = pattern.export_pattern(preset("patent-dual"), tmp_path / "pat", deg_per_px=0.1)
    img = cv2.imread(str(paths[0]), cv2.IMREAD_UNCHANGED)
    assert img.shape == (1800, 3600) and img.dtype == np.uint8
    # columns at beta = 0, 5, 10 ... deg are dark lines; mid-cell columns bare (rows mid-cell)
    row = img[int(47.5 / 0.1)]
    assert row[0] < 64 and row[25] == max(row)
    lines = paths[2].read_text().splitlines()
    assert lines[0].startswith("family,index") and len(lines) == 1 + 35 + 72
    with pytest.raises(FileExistsError):
        pattern.export_pattern(preset("patent-dual"), tmp_path / "pat", deg_per_px=0.1)
