"""Pattern: prefiltered coverage against numerical integration, codes, reflectance; the printout
(PNG chunks read back with struct, gore geometry against independent formulas, the ball model
read back with trimesh)."""

import dataclasses
import itertools
import struct
import zlib

import numpy as np
import pytest

from gridvision.render import printout
from gridvision.rig import pattern
from gridvision.rig.spec import CodingSpec, GridSpec, preset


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
    assert np.allclose(cf.beta_half_width_mm[::3], 0.35)  # bold every third line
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
    assert np.isclose(
        pattern.reflectance(np.array(a_edge), np.array(0.5 * da), np.float64(0.01), g, R1), 0.5, atol=1e-3
    )
    # a beta-line's physical width is constant: its angular half-width grows as 1 / sin(alpha)
    a_mid = np.deg2rad(32.5)
    edge_b = 0.175 / (R1 * np.sin(a_mid))
    assert np.isclose(
        pattern.reflectance(np.array(a_mid), np.array(2 * da + edge_b), np.float64(0.01), g, R1), 0.5, atol=1e-3
    )


def test_node_angles_count():
    g = GridSpec(d_alpha_deg=10, d_beta_deg=30)
    a, b, k, j = pattern.node_angles(g)
    assert len(a) == 17 * 12 and k.min() == 1 and k.max() == 17 and j.max() == 11


def test_equirectangular_rows_are_bands_of_the_same_image():
    g = GridSpec()
    full = pattern.equirectangular(g, 50.0, 1.0)
    band = pattern.equirectangular(g, 50.0, 1.0, rows=(40, 97))
    assert band.shape == (57, 360) and np.array_equal(band, full[40:97])


# --------------------------------------------------------------------------- printing (printout.py)

R50 = 50.0
DPI = 100.0  # small sheets keep the tests quick; the code is the same at 600


def _srgb8(rho):
    """sRGB 8-bit code of a linear reflectance, written out here from IEC 61966-2-1."""
    v = 12.92 * rho if rho <= 0.0031308 else 1.055 * rho ** (1 / 2.4) - 0.055
    return int(round(255 * v))


def _png_chunks(path):
    """(type, data) of every chunk of a PNG file, read with struct (CRCs checked)."""
    raw = path.read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    out, i = [], 8
    while i < len(raw):
        (n,) = struct.unpack(">I", raw[i : i + 4])
        kind, data = raw[i + 4 : i + 8], raw[i + 8 : i + 8 + n]
        (crc,) = struct.unpack(">I", raw[i + 8 + n : i + 12 + n])
        assert zlib.crc32(kind + data) == crc
        out.append((kind.decode(), data))
        i += 12 + n
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    rig = preset("patent-dual")
    spec = printout.PrintSpec(dpi=DPI, mesh_segments=72)
    out = tmp_path_factory.mktemp("print") / "pat"
    paths = printout.export_pattern(rig, out, spec)
    return rig, spec, out, paths


def test_export_writes_every_file(exported):
    rig, spec, out, paths = exported
    names = {p.name for p in paths}
    assert names == {
        "texture.png",
        "gores-1.png",
        "gores-2.png",
        "ball.glb",
        "ball.obj",
        "ball.mtl",
        "ball.png",
        "grid.toml",
        "lines.csv",
        "README.txt",
    }
    import tomllib

    doc = tomllib.loads((out / "grid.toml").read_text())
    assert doc["print"]["gores"] == 12 and doc["print"]["sheets"] == 2 and doc["print"]["dpi"] == DPI
    assert doc["grid"]["d_beta_deg"] == 5.0
    lines = (out / "lines.csv").read_text().splitlines()
    assert lines[0].startswith("family,index") and len(lines) == 1 + 35 + 72
    readme = (out / "README.txt").read_text()
    assert "12 gores" in readme and "100 %" in readme
    with pytest.raises(FileExistsError):
        printout.export_pattern(rig, out, spec)


@pytest.mark.parametrize("name", ["texture.png", "gores-1.png"])
def test_png_chunks_tag_srgb_and_dpi(exported, name):
    _, _, out, _ = exported
    chunks = _png_chunks(out / name)
    kinds = [k for k, _ in chunks]
    assert kinds[0] == "IHDR" and kinds[-1] == "IEND"
    first_idat = kinds.index("IDAT")
    for k in ("sRGB", "gAMA", "cHRM", "pHYs"):  # PNG spec: before the image data
        assert kinds.index(k) < first_idat
    d = dict(chunks)
    assert d["sRGB"] == bytes([1])  # relative colorimetric
    assert struct.unpack(">I", d["gAMA"]) == (45455,)
    assert struct.unpack(">8I", d["cHRM"]) == (31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)
    ppm_x, ppm_y, unit = struct.unpack(">IIB", d["pHYs"])
    assert unit == 1 and ppm_x == ppm_y == round(DPI / 0.0254)
    width, height, depth, colour = struct.unpack(">IIBB", d["IHDR"][:10])
    assert depth == 8 and colour == 0  # 8-bit grey
    from PIL import Image

    with Image.open(out / name) as im:
        assert im.info["srgb"] == 1 and abs(im.info["dpi"][0] - DPI) < 0.01
    if name == "texture.png":
        # the physical width is the equator, 2 pi R, to within one pixel
        assert abs(width / ppm_x * 1000 - 2 * np.pi * R50) <= 1000 / ppm_x
        assert width == 2 * height
    else:
        assert abs(width / ppm_x * 1000 - 210.0) <= 1000 / ppm_x and abs(height / ppm_y * 1000 - 297.0) <= 1000 / ppm_y


def test_texture_values_are_srgb_encoded(exported):
    import cv2

    _, _, out, _ = exported
    img = cv2.imread(str(out / "texture.png"), cv2.IMREAD_UNCHANGED)
    h, w = img.shape
    deg = 180.0 / h
    # mid-cell (alpha 47.5, beta 2.5 deg): bare surface, 0.9; on the alpha-line 45 deg far from
    # beta-lines: ink 0.1 prefiltered by at most half a texel of 0.35 mm lines (texel 0.25 mm)
    assert img[int(47.5 / deg), int(2.5 / deg)] == _srgb8(0.9)
    row = img[int(45.0 / deg)]
    assert row[int(2.5 / deg)] < _srgb8(0.5)


def test_gore_round_trip_through_the_sheet():
    rng = np.random.default_rng(5)
    alpha = np.arccos(rng.uniform(-1, 1, 4000))
    beta = rng.uniform(0, 2 * np.pi, 4000)
    for R, paper in ((R50, "a4"), (110.0, "a4")):  # whole gores; gores cut at the equator
        spec = printout.PrintSpec(dpi=300, paper=paper)
        lay = printout.layout_gores(R, spec, np.deg2rad(2.5))
        assert lay.split == (R > 100)
        sheet, x, y = lay.sheet_from_sphere(alpha, beta)
        a2, b2, inside = lay.sphere_from_sheet(sheet, x, y)
        assert inside.all()
        assert np.abs(a2 - alpha).max() < 1e-9
        db = np.angle(np.exp(1j * (b2 - beta)))
        assert np.abs(np.sin(alpha) * db).max() < 1e-9
        # the printed position rounded to its pixel centre is within a texel on the ball
        p = lay.pitch_mm
        a3, b3, ins3 = lay.sphere_from_sheet(sheet, (np.floor(x / p) + 0.5) * p, (np.floor(y / p) + 0.5) * p)
        ok = ins3  # rounding can step off a pole tip or an edge
        assert ok.mean() > 0.99
        d = np.arccos(np.clip(np.cos(alpha) * np.cos(a3) + np.sin(alpha) * np.sin(a3) * np.cos(b3 - beta), -1, 1))
        assert (R * d[ok]).max() < p


def test_gores_tile_the_sphere_and_stay_on_the_paper():
    spec = printout.PrintSpec(dpi=300, paper="a3")
    lay = printout.layout_gores(R50, spec)
    assert lay.n_sheets == 1 and len(lay.pieces) == 12
    # random sheet points: on at most one gore; gores inside the margins
    for p in lay.pieces:
        hw = np.pi * R50 / 12
        assert lay.margin_mm <= p.axis_x_mm - hw and p.axis_x_mm + hw <= lay.sheet_w_mm - lay.margin_mm
        assert lay.margin_mm <= p.top_y_mm and p.top_y_mm + np.pi * R50 <= lay.sheet_h_mm - lay.margin_mm
    # the printed area equals the sphere's, 4 pi R^2 (monte carlo over the sheet)
    rng = np.random.default_rng(1)
    n = 400000
    x, y = rng.uniform(0, lay.sheet_w_mm, n), rng.uniform(0, lay.sheet_h_mm, n)
    _, _, inside = lay.sphere_from_sheet(np.zeros(n, int), x, y)
    area = inside.mean() * lay.sheet_w_mm * lay.sheet_h_mm
    assert abs(area / (4 * np.pi * R50**2) - 1) < 0.01


def test_printed_gore_width_is_the_parallel_arc(exported):
    import cv2

    rig, spec, out, _ = exported
    lay = printout.layout_gores(R50, spec, np.deg2rad(2.5))
    img = cv2.imread(str(out / "gores-1.png"), cv2.IMREAD_UNCHANGED)
    p = lay.pitch_mm
    piece = lay.pieces[0]
    for alpha_deg in (20.0, 47.5, 90.0, 120.0, 162.5):
        a = np.deg2rad(alpha_deg)
        row = img[int((piece.top_y_mm + R50 * a) / p)]
        c = int(piece.axis_x_mm / p)
        half = np.pi * R50 / 12 + 1.4  # half a gore, its outline, half the gap
        lo, hi = c - int(half / p), c + int(half / p)
        seg = row[lo:hi]
        printed = (seg > 0) & (seg < 255)  # pattern: not paper (255), not outline (0)
        width_mm = printed.sum() * p
        expected = 2 * np.pi * R50 * np.sin(a) / 12  # the arc of that parallel in one gore
        assert abs(width_mm - expected) <= 2 * p
        # the cut outline is black just outside both edges
        idx = np.flatnonzero(printed)
        assert seg[idx[0] - 1] == 0 and seg[idx[-1] + 1] == 0


def test_sheet_pixels_show_the_grid_where_the_layout_puts_it(exported):
    import cv2

    rig, spec, out, _ = exported
    lay = printout.layout_gores(R50, spec, np.deg2rad(2.5))
    imgs = [cv2.imread(str(out / f"gores-{k + 1}.png"), cv2.IMREAD_UNCHANGED) for k in range(2)]
    p = lay.pitch_mm
    ka, jb = np.meshgrid(np.arange(3, 34), np.arange(72), indexing="ij")
    # cell centres at beta = 2.5 + 30 k deg lie on the gore cuts (beta0 = half a cell, by design)
    ka, jb = ka[jb % 6 != 0], jb[jb % 6 != 0]
    for a_deg, b_deg, want_dark in ((ka * 5.0, jb * 5.0, True), (ka * 5.0 + 2.5, jb * 5.0 + 2.5, False)):
        a, b = np.deg2rad(a_deg.ravel()), np.deg2rad(b_deg.ravel())
        sheet, x, y = lay.sheet_from_sphere(a, b)
        v = np.array([imgs[s][int(yy / p), int(xx / p)] for s, xx, yy in zip(sheet, x, y)])
        if want_dark:  # a node: ink (0.1) over most of the pixel
            assert np.all(v < _srgb8(0.5))
        else:  # a cell centre: bare surface (0.9)
            assert np.all(v == _srgb8(0.9))


def test_gore_edge_excess_against_quadrature():
    from scipy.integrate import quad

    for n in (4, 12, 36):
        ref = quad(lambda a, n=n: np.sqrt(1 + (np.pi / n * np.cos(a)) ** 2), 0, np.pi)[0] / np.pi - 1
        assert abs(printout.gore_edge_excess(n) - ref) < 1e-8


def test_srgb_round_trip_and_reference_values():
    x = np.linspace(0, 1, 1001)
    assert np.abs(printout.linear_from_srgb(printout.srgb_from_linear(x)) - x).max() < 1e-12
    assert np.isclose(printout.srgb_from_linear(0.5), 0.7353569830524495)  # IEC 61966-2-1
    assert np.isclose(printout.srgb_from_linear(0.002), 12.92 * 0.002)


def test_glb_loads_back_in_rotor_coordinates_with_matching_uvs(exported):
    import cv2
    import trimesh

    rig, spec, out, _ = exported
    mesh = trimesh.load(out / "ball.glb", force="mesh", process=False)
    v = np.asarray(mesh.vertices)
    assert np.allclose(np.linalg.norm(v, axis=1), R50, rtol=1e-6)
    assert v[:, 0].max() == pytest.approx(R50) and v[:, 0].min() == pytest.approx(-R50)  # shaft on x = u
    tex = np.asarray(mesh.visual.material.baseColorTexture.convert("L"))
    ref = cv2.imread(str(out / "texture.png"), cv2.IMREAD_UNCHANGED)
    assert tex.shape == ref.shape and np.array_equal(tex, ref)
    h, w = tex.shape
    # (alpha, beta) of each vertex from its position, computed here: alpha from +x, beta about x from +y to +z
    alpha = np.arctan2(np.hypot(v[:, 1], v[:, 2]), v[:, 0])
    beta = np.mod(np.arctan2(v[:, 2], v[:, 1]), 2 * np.pi)
    uv = np.asarray(mesh.visual.uv, float)  # trimesh: origin bottom-left
    row_uv, col_uv = (1.0 - uv[:, 1]) * h, uv[:, 0] * w
    row_ab, col_ab = alpha / np.pi * h, beta / (2 * np.pi) * w
    pole = np.sin(alpha) < 1e-6
    assert np.abs(row_uv - row_ab).max() < 1e-3
    dcol = np.mod(col_uv - col_ab + w / 2, w) - w / 2  # the seam vertex has u = 1, beta = 0
    assert np.abs(dcol[~pole]).max() < 1e-3
    # the texel the GPU samples at a vertex (away from texel edges) is the texel of its (alpha, beta)
    away = ~pole & (np.abs(row_ab - np.rint(row_ab)) > 0.01) & (np.abs(col_ab - np.rint(col_ab)) > 0.01) & (col_uv < w)
    assert away.sum() > 1000
    got = tex[np.floor(row_uv[away]).astype(int), np.floor(col_uv[away]).astype(int)]
    want = ref[np.floor(row_ab[away]).astype(int), np.floor(col_ab[away]).astype(int)]
    assert np.array_equal(got, want)


def test_obj_loads_back_with_its_texture(exported):
    import trimesh

    _, _, out, _ = exported
    assert "map_Kd ball.png" in (out / "ball.mtl").read_text()
    assert "mtllib ball.mtl" in (out / "ball.obj").read_text()[:500]
    mesh = trimesh.load(out / "ball.obj", force="mesh", process=False)
    assert np.allclose(np.linalg.norm(mesh.vertices, axis=1), R50, rtol=1e-6)
    assert mesh.visual.uv is not None and mesh.visual.material.image is not None


def test_bad_print_options_are_refused(tmp_path, monkeypatch, capsys):
    from gridvision.cli import main
    from gridvision.core import resources as _resources

    for kw, msg in (({"dpi": 0}, "dpi = 0"), ({"n_gores": 1}, "gores = 1"), ({"paper": "a5"}, "paper = 'a5'")):
        with pytest.raises(ValueError, match=msg):
            printout.PrintSpec(**kw)
    out = tmp_path / "p"
    assert main(["pattern", "export", "--out", str(out), "--dpi", "0", "--no-progress"]) == 2
    assert "dpi = 0: expected 10 .. 10000" in capsys.readouterr().err
    assert main(["pattern", "export", "--out", str(out), "--gores", "1", "--no-progress"]) == 2
    assert "gores = 1" in capsys.readouterr().err
    # a ball too large for the paper
    with pytest.raises(ValueError, match="use larger --paper"):
        printout.layout_gores(400.0, printout.PrintSpec(paper="a4"))
    # a size that would not fit in memory: refused before anything is written
    monkeypatch.setattr(_resources, "available_memory_bytes", lambda: 1 << 30)
    assert main(["pattern", "export", "--out", str(out), "--dpi", "5000", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "would need about" in err and "1.0 GiB is available" in err
    assert not out.exists() and not list(tmp_path.glob(".p.partial-*"))


def test_export_honours_deg_per_px_and_force(tmp_path):
    import cv2

    rig = preset("patent-single")
    rig = dataclasses.replace(rig, radius_mm=30.0)
    spec = printout.PrintSpec(dpi=50, deg_per_px=0.5, mesh_segments=36)
    printout.export_pattern(rig, tmp_path / "p", spec)
    img = cv2.imread(str(tmp_path / "p" / "texture.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (360, 720)
    ppm = struct.unpack(">IIB", dict(_png_chunks(tmp_path / "p" / "texture.png"))["pHYs"])[0]
    assert abs(720 / ppm * 1000 - 2 * np.pi * 30.0) <= 1000 / ppm
    (tmp_path / "p" / "extra").write_text("x")
    printout.export_pattern(rig, tmp_path / "p", spec, force=True)
    assert not (tmp_path / "p" / "extra").exists()


def test_coded_lines_print_in_order_not_mirrored():
    # grey-coded beta-lines (shades from a de Bruijn sequence): at 300 dpi the pixel nearest a
    # line's centre is all ink, so it shows that line's own shade; a mirrored or shifted gore
    # would show its neighbours' shades
    g = GridSpec(coding=CodingSpec(kind="grey", levels=3, window=4))
    rig = dataclasses.replace(preset("patent-dual"), grid=g)
    lay = printout.layout_gores(R50, printout.PrintSpec(dpi=300), np.deg2rad(2.5))
    img = printout.render_sheet(rig, lay, 0)
    shades = pattern.line_table(g).beta_reflectance
    p = lay.pitch_mm
    j = np.arange(72)  # none on a cut: beta0 is half a cell
    sheet, x, y = lay.sheet_from_sphere(np.full(len(j), np.deg2rad(47.5)), np.deg2rad(j * 5.0))
    on = sheet == 0
    assert on.sum() == 36
    got = img[(y[on] / p).astype(int), (x[on] / p).astype(int)].astype(int)
    want = np.array([_srgb8(shades[k]) for k in j[on]])
    assert len(set(want)) == 3 and np.abs(got - want).max() <= 1
    # seen from outside with the shaft up, beta grows to the right
    _, x1, _ = lay.sheet_from_sphere(np.deg2rad([90.0, 90.0]), np.deg2rad([10.0, 20.0]))
    assert x1[1] > x1[0]
