"""Printing the grid: sRGB PNGs that carry their DPI, gores that wrap onto the ball, a textured ball.

``gridvision pattern export`` writes, for one rig (:func:`export_pattern`):

* ``texture.png``: the equirectangular texture (rows alpha 0..180 deg top to bottom, columns
  beta 0..360 deg left to right, :func:`gridvision.rig.pattern.equirectangular`) at a print
  resolution: ``width_px = 2 round(pi R dpi / 25.4)``, so at the tagged DPI its width is the
  equator, 2 pi R (only the equator prints true to size: the map stretches parallels).
* ``gores-K.png``: N gores of the sphere laid out on paper sheets, to print, cut and wrap.
  A gore is the interrupted sinusoidal projection (Snyder 1987, *Map Projections: A Working
  Manual*, USGS PP 1395, eqs. 30-1, 30-2: x = R (lambda - lambda0) cos phi, y = R phi) written
  in the grid's angles (colatitude alpha from the shaft +u, longitude beta about it):
  ``x = R sin(alpha) (beta - beta_c)``, ``y = R alpha``.  Gore g spans beta in
  beta_0 + [g, g + 1) * 360 / N deg (centre beta_c), so its half-width at alpha is
  ``(pi R / N) sin(alpha)`` (:func:`gore_half_width_mm`): parallels keep their true length
  (2 pi R sin(alpha) / N per gore) and the central meridian its length pi R.  beta_0 defaults
  to half a beta cell, so where 360 / N is a whole number of beta cells every cut falls midway
  between two beta-lines and a cutting error moves bare surface, never a line.
* ``ball.glb`` and ``ball.obj`` (+ ``ball.mtl``, ``ball.png``): the sphere of radius R in rotor
  coordinates, millimetres ((u, v, w) = the file's (x, y, z): the shaft is +x), textured with
  the same equirectangular texture, built by :func:`gridvision.render.mesh.grid_sphere_mesh`.

Pixel values of every PNG are the sRGB encoding (IEC 61966-2-1, :func:`srgb_from_linear`) of
the pattern's linear reflectance (8-bit grey), and each PNG carries the chunks a print shop
reads (PNG 2nd ed., W3C 2003, sec. 11.3.3.5 and 11.3.5.3): ``sRGB`` (rendering intent 1,
relative colorimetric: paper white is sRGB white, in-gamut greys kept), the ``gAMA`` (45455)
and ``cHRM`` values the spec gives for sRGB, and ``pHYs`` with the DPI in pixels per metre.
Sheet coordinates are millimetres from the sheet's top-left corner, x right, y down; pixel
(row i, column j) covers [j, j + 1) x [i, i + 1) pixel pitches (its centre at + 0.5).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.conventions import direction_from_rotor_alpha_beta
from ..rig import pattern

__all__ = [
    "PAPER_SIZES_MM",
    "MM_PER_INCH",
    "MAX_MODEL_TEXTURE_PX",
    "PrintSpec",
    "GorePiece",
    "GoreLayout",
    "srgb_from_linear",
    "linear_from_srgb",
    "write_png",
    "gore_half_width_mm",
    "gore_from_sphere",
    "sphere_from_gore",
    "gore_edge_excess",
    "layout_gores",
    "texture_geometry",
    "render_texture",
    "render_sheet",
    "ball_mesh",
    "export_bytes",
    "export_pattern",
]

#: paper sizes (portrait width, height) in mm: ISO 216 A4 and A3, US Letter (8.5 x 11 in)
PAPER_SIZES_MM = {"a4": (210.0, 297.0), "a3": (297.0, 420.0), "letter": (215.9, 279.4)}
MM_PER_INCH = 25.4
#: largest texture side of the GLB/OBJ model (what common GPUs and viewers accept)
MAX_MODEL_TEXTURE_PX = 8192
#: sRGB rendering intent written into the PNGs: 1 = relative colorimetric
SRGB_INTENT = 1
# PNG 2nd ed. sec. 11.3.3.5: the gAMA and cHRM values to write beside an sRGB chunk (x 100000)
_SRGB_GAMA = 45455
_SRGB_CHRM = (31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)

# sheet furniture (mm): gap between pieces (cutting clearance), label bands above and below a
# piece, the footer with the scale bar and the instructions
_GAP_MM, _LABEL_TOP_MM, _LABEL_BOTTOM_MM, _FOOTER_MM = 3.0, 6.0, 4.5, 17.0
# texels per band when building a texture or a sheet (bounds the float64 working set)
_BAND_TEXELS = 1 << 20
# working set, upper bounds: per texel of a float64 band (reflectance temporaries), per model
# texel (RGB array, PIL image, PNG bytes, GLB buffer); the estimate for R = 50 mm at 600 dpi is
# 873 MiB against a measured peak RSS of 533 MiB (the whole process), at 1200 dpi 1122 MiB
_BYTES_PER_BAND_TEXEL = 400
_BYTES_PER_MODEL_TEXEL = 16


@dataclass(frozen=True)
class PrintSpec:
    """How to print a pattern (the ``pattern export`` options).

    ``dpi``: print resolution of every PNG (dots per inch, 10 .. 10000); ``n_gores``: gores
    around the shaft (3 .. 360); ``paper``: a key of :data:`PAPER_SIZES_MM`; ``margin_mm``: blank
    border of a sheet; ``beta0_deg``: where gore 1 starts (None: half a beta cell, so cuts fall
    between beta-lines); ``deg_per_px``: the texture's resolution instead of ``dpi`` (its DPI tag
    then follows from it); ``mesh_segments``: meridians of the ball model (rings: half that).
    """

    dpi: float = 600.0
    n_gores: int = 12
    paper: str = "a4"
    margin_mm: float = 10.0
    beta0_deg: float | None = None
    deg_per_px: float | None = None
    mesh_segments: int = 360

    def __post_init__(self):
        if not (math.isfinite(self.dpi) and 10.0 <= self.dpi <= 10000.0):
            raise ValueError(f"dpi = {self.dpi:g}: expected 10 .. 10000 dots per inch (--dpi)")
        if int(self.n_gores) != self.n_gores or not 3 <= self.n_gores <= 360:
            raise ValueError(
                f"gores = {self.n_gores}: expected a whole number 3 .. 360 (--gores); fewer than 3 "
                f"gores cannot be wrapped onto a ball"
            )
        if self.paper not in PAPER_SIZES_MM:
            raise ValueError(f"paper = {self.paper!r}: expected one of {', '.join(PAPER_SIZES_MM)} (--paper)")
        if not (math.isfinite(self.margin_mm) and 0.0 <= self.margin_mm <= 50.0):
            raise ValueError(f"margin_mm = {self.margin_mm:g}: expected 0 .. 50")
        if self.beta0_deg is not None and not math.isfinite(self.beta0_deg):
            raise ValueError(f"beta0_deg = {self.beta0_deg}: expected a finite angle")
        if self.deg_per_px is not None and not (0.001 <= self.deg_per_px <= 5.0):
            raise ValueError(f"deg_per_px = {self.deg_per_px:g}: expected 0.001 .. 5 (--deg-per-px)")
        if int(self.mesh_segments) != self.mesh_segments or not 8 <= self.mesh_segments <= 4096:
            raise ValueError(f"mesh_segments = {self.mesh_segments}: expected a whole number 8 .. 4096")


# --------------------------------------------------------------------------- sRGB and PNG


def srgb_from_linear(x: np.ndarray) -> np.ndarray:
    """sRGB encoding of linear values in [0, 1] (IEC 61966-2-1): 12.92 x below 0.0031308, else
    1.055 x^(1/2.4) - 0.055.  Same shape, float64."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def linear_from_srgb(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`srgb_from_linear` (IEC 61966-2-1 decoding), values in [0, 1]."""
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def _encode_u8(rho: np.ndarray) -> np.ndarray:
    return np.rint(srgb_from_linear(rho) * 255.0).astype(np.uint8)


def write_png(path: str | Path, image_u8: np.ndarray, dpi: float) -> None:
    """Write an 8-bit grey ``(H, W)`` (or RGB ``(H, W, 3)``) image of sRGB-encoded values as PNG
    with the ``sRGB``, ``gAMA``, ``cHRM`` and ``pHYs`` chunks (module docstring); ``dpi`` goes
    into pHYs as round(dpi / 0.0254) pixels per metre."""
    from PIL import Image, PngImagePlugin

    img = np.ascontiguousarray(image_u8)
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"{path}: expected an (H, W) or (H, W, 3) uint8 image, got {img.dtype} {img.shape}")
    info = PngImagePlugin.PngInfo()
    info.add(b"sRGB", bytes([SRGB_INTENT]))
    info.add(b"gAMA", _SRGB_GAMA.to_bytes(4, "big"))
    info.add(b"cHRM", b"".join(v.to_bytes(4, "big") for v in _SRGB_CHRM))
    Image.fromarray(img).save(str(path), format="PNG", pnginfo=info, dpi=(float(dpi), float(dpi)))


# --------------------------------------------------------------------------- gores


def gore_half_width_mm(alpha_rad: np.ndarray, n_gores: int, radius_mm: float) -> np.ndarray:
    """Half-width across a gore at colatitude ``alpha_rad`` (mm on paper): (pi R / N) sin(alpha),
    the sinusoidal gore (module docstring); the full width is the arc 2 pi R sin(alpha) / N."""
    return (np.pi * radius_mm / n_gores) * np.sin(np.asarray(alpha_rad, dtype=np.float64))


def gore_from_sphere(
    alpha_rad: np.ndarray, beta_rad: np.ndarray, n_gores: int, radius_mm: float, beta0_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotor grid angles -> (gore index 0 .. N-1, x_mm, y_mm) in that gore's own frame.

    Gore g covers beta in beta0 + [g, g + 1) 2 pi / N; x is across it (right = growing beta, as
    seen from outside the ball with the shaft up), y down its central meridian from the pole
    alpha = 0: x = R sin(alpha) (beta - beta_c), y = R alpha (Snyder 1987, eqs. 30-1, 30-2).
    """
    a = np.asarray(alpha_rad, dtype=np.float64)
    t = np.mod(np.asarray(beta_rad, dtype=np.float64) - beta0_rad, 2.0 * np.pi)
    w = 2.0 * np.pi / n_gores
    g = np.minimum(np.floor(t / w).astype(np.int64), n_gores - 1)
    x = radius_mm * np.sin(a) * (t - (g + 0.5) * w)
    return g, x, radius_mm * a


def sphere_from_gore(
    gore: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray, n_gores: int, radius_mm: float, beta0_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`gore_from_sphere`: (alpha_rad, beta_rad in [0, 2 pi), inside).

    ``inside``: the point lies on the gore (0 <= alpha <= pi, |x| <= the half-width); outside
    it the angles are the projection's continuation (beta 0 at a pole)."""
    x = np.asarray(x_mm, dtype=np.float64)
    a = np.asarray(y_mm, dtype=np.float64) / radius_mm
    s = radius_mm * np.sin(a)
    tol = 1e-9 * radius_mm
    inside = (a >= 0.0) & (a <= np.pi) & (np.abs(x) <= gore_half_width_mm(a, n_gores, radius_mm) + tol)
    db = np.divide(x, s, out=np.zeros(np.broadcast(x, s).shape), where=np.abs(s) > 1e-300)
    w = 2.0 * np.pi / n_gores
    beta = np.mod(beta0_rad + (np.asarray(gore) + 0.5) * w + db, 2.0 * np.pi)
    return a, beta, inside


def gore_edge_excess(n_gores: int) -> float:
    """How much longer a gore's cut edge is on paper than the meridian it meets on the ball:
    (1 / pi) int_0^pi sqrt(1 + (pi / N)^2 cos^2 alpha) d alpha - 1 (the edge is the curve
    x = (pi R / N) sin(y / R)); about (pi / N)^2 / 4, 1.7 % for 12 gores.  The paper takes it up
    as a slight stretch or crease near the edges."""
    a = np.linspace(0.0, np.pi, 20001)
    f = np.sqrt(1.0 + (np.pi / n_gores * np.cos(a)) ** 2)
    return float(np.sum((f[1:] + f[:-1]) * 0.5) / (len(a) - 1) - 1.0)


@dataclass(frozen=True)
class GorePiece:
    """One piece to cut: gore ``gore`` (0-based) from colatitude ``alpha0_rad`` to ``alpha1_rad``
    on sheet ``sheet`` (0-based), its central meridian at x = ``axis_x_mm`` and alpha0 at
    y = ``top_y_mm`` (sheet coordinates, mm from the top-left corner)."""

    gore: int
    alpha0_rad: float
    alpha1_rad: float
    sheet: int
    axis_x_mm: float
    top_y_mm: float


@dataclass(frozen=True)
class GoreLayout:
    """Where every gore piece lies on which sheet (:func:`layout_gores`); lengths mm.

    ``sheet_w_mm`` x ``sheet_h_mm`` is the sheet as printed (landscape already swapped);
    ``split``: gores are cut in two at the equator (a whole gore did not fit the paper).
    """

    radius_mm: float
    n_gores: int
    beta0_rad: float
    dpi: float
    paper: str
    landscape: bool
    sheet_w_mm: float
    sheet_h_mm: float
    margin_mm: float
    n_sheets: int
    split: bool
    outline_mm: float
    pieces: tuple[GorePiece, ...]

    @property
    def pitch_mm(self) -> float:
        """Pixel pitch on paper (mm): 25.4 / dpi."""
        return MM_PER_INCH / self.dpi

    @property
    def sheet_shape_px(self) -> tuple[int, int]:
        """(rows, columns) of a sheet image."""
        return int(round(self.sheet_h_mm / self.pitch_mm)), int(round(self.sheet_w_mm / self.pitch_mm))

    def gore_beta_range_deg(self, gore: int) -> tuple[float, float]:
        """beta range of a gore (deg, start in [0, 360), end = start + 360 / N)."""
        b0 = (math.degrees(self.beta0_rad) + gore * 360.0 / self.n_gores) % 360.0
        return b0, b0 + 360.0 / self.n_gores

    def _table(self):
        halves = 2 if self.split else 1
        t = np.zeros((4, self.n_gores, halves))
        for p in self.pieces:
            h = 1 if (self.split and p.alpha0_rad >= np.pi / 2 - 1e-12) else 0
            t[:, p.gore, h] = (p.sheet, p.axis_x_mm, p.top_y_mm, p.alpha0_rad)
        return t

    def sheet_from_sphere(
        self, alpha_rad: np.ndarray, beta_rad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotor grid angles -> (sheet index, x_mm, y_mm): where that point of the ball is printed."""
        g, x, y = gore_from_sphere(alpha_rad, beta_rad, self.n_gores, self.radius_mm, self.beta0_rad)
        h = (np.asarray(alpha_rad) >= np.pi / 2).astype(np.int64) if self.split else np.zeros_like(g)
        sheet, ax, ty, a0 = self._table()[:, g, h]
        return sheet.astype(np.int64), ax + x, ty + (y - self.radius_mm * a0)

    def sphere_from_sheet(
        self, sheet: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inverse of :meth:`sheet_from_sphere`: (alpha_rad, beta_rad, inside); NaN angles where
        the sheet position is on no gore."""
        sheet, x, y = np.broadcast_arrays(np.asarray(sheet), np.asarray(x_mm, float), np.asarray(y_mm, float))
        alpha = np.full(x.shape, np.nan)
        beta = np.full(x.shape, np.nan)
        hit = np.zeros(x.shape, bool)
        for p in self.pieces:
            a, b, ins = sphere_from_gore(
                p.gore,
                x - p.axis_x_mm,
                y - p.top_y_mm + self.radius_mm * p.alpha0_rad,
                self.n_gores,
                self.radius_mm,
                self.beta0_rad,
            )
            ins &= (sheet == p.sheet) & (a >= p.alpha0_rad - 1e-12) & (a <= p.alpha1_rad + 1e-12) & ~hit
            alpha = np.where(ins, a, alpha)
            beta = np.where(ins, b, beta)
            hit |= ins
        return alpha, beta, hit


def layout_gores(radius_mm: float, spec: PrintSpec, beta0_rad: float = 0.0) -> GoreLayout:
    """Lay N gores side by side on sheets of ``spec.paper`` (portrait or landscape, whichever
    needs fewer sheets; whole gores if one fits, else gores cut at the equator).

    Pieces sit in rows inside the margins, ``_GAP_MM`` apart, with a label band above and below
    each and a footer (scale bar, instructions) at the bottom; their axes and tops are snapped to
    the pixel grid.  Raises ``ValueError`` when even a half gore does not fit the paper.
    """
    R, N = float(radius_mm), int(spec.n_gores)
    pitch = MM_PER_INCH / spec.dpi
    outline = max(0.2, pitch)
    hw = np.pi * R / N
    piece_w = 2.0 * (hw + outline)
    pw, ph = PAPER_SIZES_MM[spec.paper]
    m = spec.margin_mm
    for split in (False, True):
        length = np.pi * R / (2.0 if split else 1.0)
        piece_h = length + 2.0 * outline + _LABEL_TOP_MM + _LABEL_BOTTOM_MM
        n_pieces = N * (2 if split else 1)
        best = None
        for landscape in (False, True):
            W, H = (ph, pw) if landscape else (pw, ph)
            uw, uh = W - 2 * m, H - 2 * m - _FOOTER_MM
            per_row = int((uw + _GAP_MM) // (piece_w + _GAP_MM))
            n_rows = int((uh + _GAP_MM) // (piece_h + _GAP_MM))
            if per_row < 1 or n_rows < 1:
                continue
            sheets = -(-n_pieces // (per_row * n_rows))
            if best is None or sheets < best[0]:
                best = (sheets, landscape, W, H, per_row, n_rows)
        if best is not None:
            break
    else:
        raise ValueError(
            f"a gore of a ball of radius {R:g} mm is {np.pi * R:.0f} mm long ({np.pi * R / 2:.0f} mm when cut at "
            f"the equator) and {2 * hw:.1f} mm wide; {spec.paper} paper ({pw:g} x {ph:g} mm, {m:g} mm margins) "
            f"holds neither: use larger --paper" + (" or more --gores" if piece_w > min(pw, ph) - 2 * m else "")
        )
    sheets, landscape, W, H, per_row, n_rows = best
    uw = W - 2 * m
    x_left = m + (uw - (per_row * piece_w + (per_row - 1) * _GAP_MM)) / 2.0
    halves = [(0.0, np.pi / 2), (np.pi / 2, np.pi)] if split else [(0.0, np.pi)]
    pieces = []
    q = 0
    for g in range(N):
        for a0, a1 in halves:
            s, slot = divmod(q, per_row * n_rows)
            r, c = divmod(slot, per_row)
            ax = x_left + c * (piece_w + _GAP_MM) + piece_w / 2.0
            ty = m + r * (piece_h + _GAP_MM) + _LABEL_TOP_MM + outline
            ax = (math.floor(ax / pitch) + 0.5) * pitch  # the axis through pixel centres
            ty = round(ty / pitch) * pitch  # the top on a pixel edge
            pieces.append(GorePiece(g, float(a0), float(a1), s, float(ax), float(ty)))
            q += 1
    return GoreLayout(
        radius_mm=R,
        n_gores=N,
        beta0_rad=float(beta0_rad),
        dpi=float(spec.dpi),
        paper=spec.paper,
        landscape=bool(landscape),
        sheet_w_mm=float(W),
        sheet_h_mm=float(H),
        margin_mm=float(m),
        n_sheets=int(sheets),
        split=bool(split),
        outline_mm=float(outline),
        pieces=tuple(pieces),
    )


def _reflectance_at(grid, radius_mm: float, alpha: np.ndarray, beta: np.ndarray, foot_mm: float, table):
    p = None
    if grid.texture_amplitude > 0 or grid.defect_count > 0:
        p = direction_from_rotor_alpha_beta(alpha, beta) * radius_mm
    return pattern.reflectance(alpha, beta, np.float64(foot_mm), grid, radius_mm, table, p_rotor_mm=p)


def _put_text(
    img: np.ndarray, text: str, x_px: float, y_px: float, height_px: float, max_width_px: float, anchor: str = "center"
) -> None:
    """Black Hershey text centred (or left-aligned) on (x, y), scaled to ``height_px`` cap height
    and shrunk to fit ``max_width_px``."""
    import cv2

    font = cv2.FONT_HERSHEY_SIMPLEX
    (_, h1), _ = cv2.getTextSize("X", font, 1.0, 1)
    scale = height_px / h1
    thick = max(1, int(round(height_px / 10)))
    (w, h), _ = cv2.getTextSize(text, font, scale, thick)
    if w > max_width_px > 0:
        scale *= max_width_px / w
        thick = max(1, int(round(thick * max_width_px / w)))
        (w, h), _ = cv2.getTextSize(text, font, scale, thick)
    x0 = x_px - w / 2.0 if anchor == "center" else x_px
    cv2.putText(img, text, (int(round(x0)), int(round(y_px + h / 2.0))), font, scale, 0, thick, cv2.LINE_AA)


def _piece_box(layout: GoreLayout, p: GorePiece) -> tuple[int, int, int, int]:
    """Pixel rows i0:i1 and columns j0:j1 that hold a piece and its outline."""
    pitch, band, R = layout.pitch_mm, layout.outline_mm, layout.radius_mm
    rows, cols = layout.sheet_shape_px
    hw_max = float(gore_half_width_mm(np.clip(np.pi / 2, p.alpha0_rad, p.alpha1_rad), layout.n_gores, R))
    j0 = max(0, int(math.floor((p.axis_x_mm - hw_max - band) / pitch)) - 1)
    j1 = min(cols, int(math.ceil((p.axis_x_mm + hw_max + band) / pitch)) + 1)
    i0 = max(0, int(math.floor((p.top_y_mm - band) / pitch)) - 1)
    i1 = min(rows, int(math.ceil((p.top_y_mm + R * (p.alpha1_rad - p.alpha0_rad) + band) / pitch)) + 1)
    return i0, i1, j0, j1


def _piece_box_px(layout: GoreLayout, p: GorePiece) -> int:
    i0, i1, j0, j1 = _piece_box(layout, p)
    return max(0, i1 - i0) * max(0, j1 - j0)


def render_sheet(rig, layout: GoreLayout, sheet: int, on_pixels=None) -> np.ndarray:
    """Sheet ``sheet`` as an 8-bit grey ``(rows, cols)`` image of sRGB-encoded values.

    Each pixel centre on a piece is mapped to the ball (:meth:`GoreLayout.sphere_from_sheet`'s
    formula) and samples :func:`gridvision.rig.pattern.reflectance` prefiltered over half a pixel
    pitch, as :func:`gridvision.rig.pattern.equirectangular` does; paper is white (255); the cut
    outline is a black band ``outline_mm`` wide just outside each piece; labels: the gore's
    number above its top (N / S for halves), its beta range below; the footer: a scale bar
    and the instructions.  ``on_pixels(n)`` is called after each band of n pixels (a progress bar).
    """
    grid, R, N = rig.grid, layout.radius_mm, layout.n_gores
    pitch = layout.pitch_mm
    rows, cols = layout.sheet_shape_px
    img = np.full((rows, cols), 255, np.uint8)
    table = pattern.line_table(grid)
    band = layout.outline_mm
    foot = 0.5 * pitch
    for p in layout.pieces:
        if p.sheet != sheet:
            continue
        length = R * (p.alpha1_rad - p.alpha0_rad)
        hw_max = float(gore_half_width_mm(np.clip(np.pi / 2, p.alpha0_rad, p.alpha1_rad), N, R))
        i0, i1, j0, j1 = _piece_box(layout, p)
        x = (np.arange(j0, j1) + 0.5) * pitch - p.axis_x_mm
        step = max(1, _BAND_TEXELS // max(1, j1 - j0))
        for r0 in range(i0, i1, step):
            r1 = min(i1, r0 + step)
            y = (np.arange(r0, r1) + 0.5) * pitch - p.top_y_mm
            alpha = (p.alpha0_rad + y / R)[:, None]
            hw = gore_half_width_mm(np.clip(alpha, p.alpha0_rad, p.alpha1_rad), N, R)
            d = np.maximum(np.abs(x)[None, :] - hw, np.maximum(R * (p.alpha0_rad - alpha), R * (alpha - p.alpha1_rad)))
            inside = d <= 0.0
            outline = (d > 0.0) & (d <= band)
            A, X = np.broadcast_arrays(alpha, x[None, :])
            a_in = A[inside]
            _, b_in, _ = sphere_from_gore(p.gore, X[inside], R * a_in, N, R, layout.beta0_rad)
            block = img[r0:r1, j0:j1]
            block[inside] = _encode_u8(_reflectance_at(grid, R, a_in, b_in, foot, table))
            block[outline] = 0
            if on_pixels is not None:
                on_pixels(block.size)
        # labels: number above the top, beta range below the bottom
        name = f"{p.gore + 1}" + (("N" if p.alpha0_rad < np.pi / 2 - 1e-9 else "S") if layout.split else "")
        room = (2 * hw_max + _GAP_MM) / pitch
        _put_text(img, name, p.axis_x_mm / pitch, (p.top_y_mm - band - _LABEL_TOP_MM / 2) / pitch, 3.5 / pitch, room)
        b0, b1 = layout.gore_beta_range_deg(p.gore)
        _put_text(
            img,
            f"{b0:.4g}-{b1 % 360:.4g}",
            p.axis_x_mm / pitch,
            (p.top_y_mm + length + band + _LABEL_BOTTOM_MM / 2) / pitch,
            1.8 / pitch,
            room,
        )
    _draw_footer(img, rig, layout, sheet)
    return img


def _draw_footer(img: np.ndarray, rig, layout: GoreLayout, sheet: int) -> None:
    pitch = layout.pitch_mm
    m = layout.margin_mm
    uw = layout.sheet_w_mm - 2 * m
    bar_mm = 50.0 if uw >= 120.0 else 20.0
    y_bar = layout.sheet_h_mm - m - _FOOTER_MM + 2.0
    x0 = int(round(m / pitch))
    x1 = x0 + int(round(bar_mm / pitch))  # the bar is bar_mm to half a pixel
    r0, r1 = int(round(y_bar / pitch)), int(round((y_bar + 1.0) / pitch))
    img[r0:r1, x0:x1] = 0
    for k in range(int(bar_mm // 10) + 1):  # ticks every 10 mm
        c = x0 + int(round(k * 10.0 / pitch))
        w = max(1, int(round(0.3 / pitch)))
        img[r0 - int(round(1.5 / pitch)) : r1, max(0, c - w // 2) : c - w // 2 + w] = 0
    _put_text(
        img,
        f"{bar_mm:g} mm",
        (m + bar_mm + 2.0) / pitch,
        (y_bar + 0.5) / pitch,
        2.5 / pitch,
        (uw - bar_mm - 2.0) / pitch,
        anchor="left",
    )
    R, N = layout.radius_mm, layout.n_gores
    lines = [
        f"gridvision pattern, rig {rig.name}: ball radius {R:g} mm, {N} gores of {360 / N:g} deg, "
        f"sheet {sheet + 1} of {layout.n_sheets}, {layout.dpi:g} dpi",
        "print at 100 % (actual size, no fit to page) and check the bar; cut just inside the black outline",
        (
            "N pieces: tip to the shaft point P (alpha 0); S pieces: tip to the opposite pole; join N and S "
            "at the equator"
            if layout.split
            else "the tip above each number goes to the shaft point P (alpha 0)"
        )
        + "; beta grows to the right; printed side out",
    ]
    for k, text in enumerate(lines):
        _put_text(img, text, m / pitch, (y_bar + 4.5 + 3.6 * k) / pitch, 2.0 / pitch, uw / pitch, anchor="left")


# --------------------------------------------------------------------------- texture and model


def texture_geometry(radius_mm: float, spec: PrintSpec) -> tuple[int, int, float, float]:
    """(height_px, width_px, deg_per_px, dpi) of the equirectangular texture.

    From the DPI: width = 2 round(pi R dpi / 25.4) (the equator at that DPI, even so that texels
    are square: height = width / 2); from ``spec.deg_per_px``: height = round(180 / deg_per_px),
    width = round(360 / deg_per_px), and the DPI that makes the width 2 pi R.
    """
    if spec.deg_per_px is not None:
        h, w = int(round(180.0 / spec.deg_per_px)), int(round(360.0 / spec.deg_per_px))
        return h, w, 180.0 / h, w * MM_PER_INCH / (2.0 * np.pi * radius_mm)
    w = 2 * int(round(np.pi * radius_mm * spec.dpi / MM_PER_INCH))
    return w // 2, w, 360.0 / w, float(spec.dpi)


def render_texture(grid, radius_mm: float, height_px: int, on_band=None) -> np.ndarray:
    """Equirectangular texture ``(height_px, 2 height_px)`` uint8, sRGB-encoded reflectance,
    built in bands of :func:`gridvision.rig.pattern.equirectangular` rows; ``on_band(n)`` after
    each band of n texels."""
    w = 2 * height_px
    out = np.empty((height_px, w), np.uint8)
    step = max(1, _BAND_TEXELS // w)
    for r0 in range(0, height_px, step):
        r1 = min(height_px, r0 + step)
        out[r0:r1] = _encode_u8(pattern.equirectangular(grid, radius_mm, 180.0 / height_px, rows=(r0, r1)))
        if on_band is not None:
            on_band((r1 - r0) * w)
    return out


def ball_mesh(rig, texture_u8: np.ndarray, segments: int = 360, obj: bool = False):
    """The ball as a textured ``trimesh.Trimesh`` in rotor coordinates (mm; +x = +u, the shaft).

    Geometry and UVs from :func:`gridvision.render.mesh.grid_sphere_mesh` with one texture
    period over the whole circle: s = beta / 2 pi, t = 1 - alpha / pi (trimesh's and OBJ's
    origin bottom-left; glTF's v = 1 - t), so row 0 of ``texture_u8`` (sRGB-encoded, alpha 0)
    sits at the shaft.  Smooth vertex normals; a PBR material (base colour 1, metallic 0,
    roughness 1) for GLB, or with ``obj`` a plain diffuse one (Kd 1, Ks 0) for OBJ/MTL.
    """
    import trimesh
    from PIL import Image

    from .mesh import grid_sphere_mesh

    pos, uv, faces = grid_sphere_mesh(rig, int(segments), rig.grid.n_beta_lines)
    tex = np.asarray(texture_u8)
    image = Image.fromarray(np.repeat(tex[..., None], 3, axis=-1) if tex.ndim == 2 else tex)
    if obj:
        mat = trimesh.visual.material.SimpleMaterial(
            name="ball",
            image=image,
            diffuse=[255, 255, 255, 255],
            ambient=[255, 255, 255, 255],
            specular=[0, 0, 0, 255],
            glossiness=1.0,
        )
    else:
        mat = trimesh.visual.material.PBRMaterial(
            name="ball", baseColorTexture=image, baseColorFactor=[1.0] * 4, metallicFactor=0.0, roughnessFactor=1.0
        )
    mesh = trimesh.Trimesh(
        vertices=pos.astype(np.float64),
        faces=faces,
        visual=trimesh.visual.TextureVisuals(uv=uv, material=mat),
        process=False,
    )
    mesh.vertex_normals = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    return mesh


def _model_texture_height(tex_h: int) -> int:
    return min(tex_h, MAX_MODEL_TEXTURE_PX // 2)


def export_bytes(rig, spec: PrintSpec, layout: GoreLayout | None = None) -> int:
    """Working set of :func:`export_pattern` (bytes): the uint8 texture, one float band, the
    largest sheet and the model's texture in its copies (constants measured, see the test)."""
    h, w, _, _ = texture_geometry(rig.radius_mm, spec)
    mh = _model_texture_height(h)
    sheet = 0
    if layout is not None:
        r, c = layout.sheet_shape_px
        sheet = r * c
    return int(2 * h * w + _BAND_TEXELS * _BYTES_PER_BAND_TEXEL + max(2 * sheet, 2 * mh * mh * _BYTES_PER_MODEL_TEXEL))


def _readme(rig, spec: PrintSpec, layout: GoreLayout, tex: tuple, sheet_names: list[str]) -> str:
    h, w, dpp, dpi_t = tex
    R, N = rig.radius_mm, spec.n_gores
    rows, cols = layout.sheet_shape_px
    orient = "landscape" if layout.landscape else "portrait"
    sheets = "\n".join(
        f"{n:<13} gore sheet {k + 1} of {layout.n_sheets}: {spec.paper} {orient}, "
        f"{layout.sheet_w_mm:g} x {layout.sheet_h_mm:g} mm = {cols} x {rows} px at {spec.dpi:g} dpi"
        for k, n in enumerate(sheet_names)
    )
    b_first = layout.gore_beta_range_deg(0)[0]
    tw, th = w * MM_PER_INCH / dpi_t, h * MM_PER_INCH / dpi_t
    cut = (b_first + np.arange(N) * 360.0 / N) / rig.grid.d_beta_deg
    off = float(np.abs(cut - np.rint(cut)).min()) * rig.grid.d_beta_deg
    if off > 0.25 * rig.grid.d_beta_deg:
        cuts = (
            f"Every cut is at least {off:.3g} deg of beta from a beta-line, so a cutting error\n"
            f"moves bare surface, never a line."
        )
    else:
        cuts = (
            f"Some cuts lie on or within {off:.3g} deg of a beta-line (360 / N is not a whole number\n"
            f"of {rig.grid.d_beta_deg:g} deg cells): cut those exactly, or choose --gores so that it is."
        )
    if layout.split:
        pieces = (
            "each cut in two at the equator (N: alpha 0..90 deg, S: 90..180 deg; a whole gore does not fit the paper)"
        )
        glue = (
            "3. Glue piece 1N with its tip at the shaft point P (alpha 0) and piece 1S with its tip at\n"
            "   the opposite pole, joined at the equator, printed side out; the next gores follow\n"
            "   with growing beta"
        )
    else:
        pieces = "each one piece"
        glue = (
            "3. Glue gore 1 with the tip above its number at the shaft point P (alpha 0), printed side\n"
            "   out; the next gores follow with growing beta"
        )
    return f"""Printable grid pattern of rig {rig.name!r} (gridvision pattern export)

Ball radius {R:g} mm: equator {2 * np.pi * R:.2f} mm, pole to pole along a meridian {np.pi * R:.2f} mm.
Every PNG is 8-bit grey, the sRGB encoding (IEC 61966-2-1) of the pattern's linear reflectance,
tagged sRGB (relative colorimetric) with gAMA and cHRM, and with its resolution (pHYs).

texture.png   equirectangular map: rows alpha 0..180 deg (top: the shaft point P), columns
              beta 0..360 deg; {w} x {h} px at {dpi_t:.6g} dpi = {tw:.2f} x {th:.2f} mm,
              {dpp:.6g} deg per pixel. Only its width (the equator) is true to size.
{sheets}
ball.glb      the textured ball in rotor coordinates, millimetres (x = u = the shaft, y = v,
              z = w); glTF viewers read metres, so it shows 1000 times too large
ball.obj      the same as OBJ, with ball.mtl and its texture ball.png
grid.toml     the grid definition and every figure here; lines.csv: each line's code and width

Gores: {N} gores of {360 / N:g} deg of beta each, gore 1 from beta = {b_first:g} deg (the label below a
gore gives its beta range), {pieces}. A gore is the sinusoidal projection: half-width
(pi R / N) sin(alpha), {np.pi * R / N:.2f} mm at the equator; length {np.pi * R:.2f} mm along its centre line.
Its cut edges are {100 * gore_edge_excess(N):.2f} % longer than the meridians they meet on the ball;
the paper takes that up near the edges.
{cuts}

To make the ball:
1. Print every gores-*.png at 100 % (actual size, no "fit to page") on thin matte paper and
   measure the scale bar: it must be the length printed beside it.
2. Cut each piece just inside its black outline (the outline lies outside the pattern).
{glue}
   (to the right, seen from outside with P up), edge to edge.
4. Check: the alpha-lines (latitude circles about the shaft) run on round the ball without
   steps between gores.
"""


def export_pattern(
    rig, out_dir, spec: PrintSpec | None = None, force: bool = False, progress: bool = False
) -> list[Path]:
    """Write the printable pattern of ``rig`` into the folder ``out_dir`` (module docstring):
    texture.png, gores-1.png .. gores-K.png, ball.glb, ball.obj/.mtl/.png, grid.toml, lines.csv
    and README.txt, built in a staged folder (nothing replaced unless ``force``).

    Refuses (``ValueError``) bad options and a layout that does not fit the paper, and
    (``ResourceError``) sizes that would not fit in memory, before writing anything.  Returns
    the written paths.
    """
    from ..core.resources import check_memory
    from ..io import files as gio
    from ..rig.spec import dump_toml

    spec = PrintSpec() if spec is None else spec
    grid, R = rig.grid, rig.radius_mm
    out = Path(out_dir)
    gio.check_output_dir(out, force)
    beta0_deg = grid.d_beta_deg / 2.0 if spec.beta0_deg is None else float(spec.beta0_deg)
    layout = layout_gores(R, spec, np.deg2rad(beta0_deg))
    tex_geom = texture_geometry(R, spec)
    h, w, dpp, dpi_t = tex_geom
    if not 0.001 <= dpp <= 5.0:
        raise ValueError(f"dpi = {spec.dpi:g} gives a texture of {dpp:.3g} deg per pixel: expected 0.001 .. 5")
    check_memory(
        export_bytes(rig, spec, layout), f"a pattern of a {R:g} mm ball at {spec.dpi:g} dpi (texture {w} x {h} px)"
    )
    mh = _model_texture_height(h)
    sheet_names = [f"gores-{k + 1}.png" for k in range(layout.n_sheets)]
    work = 2 * h * h + (2 * mh * mh if mh != h else 0) + sum(_piece_box_px(layout, p) for p in layout.pieces)
    bar = _progress(work, progress)
    try:
        with gio.staged_directory(out, force=force) as tmp:
            tex = render_texture(grid, R, h, on_band=bar.update)
            write_png(tmp / "texture.png", tex, dpi_t)
            model_tex = tex if mh == h else render_texture(grid, R, mh, on_band=bar.update)
            del tex
            for k, name in enumerate(sheet_names):
                write_png(tmp / name, render_sheet(rig, layout, k, on_pixels=bar.update), spec.dpi)
            (tmp / "ball.glb").write_bytes(ball_mesh(rig, model_tex, spec.mesh_segments).export(file_type="glb"))
            import trimesh

            text, files = trimesh.exchange.obj.export_obj(
                ball_mesh(rig, model_tex, spec.mesh_segments, obj=True),
                include_normals=True,
                return_texture=True,
                mtl_name="ball.mtl",
            )
            gio.atomic_write_text(tmp / "ball.obj", text)
            for name, data in files.items():
                (tmp / name).write_bytes(data)
            gio.atomic_write_text(tmp / "grid.toml", dump_toml(_grid_doc(rig, spec, layout, tex_geom, mh, beta0_deg)))
            gio.atomic_write_text(tmp / "lines.csv", _lines_csv(grid))
            gio.atomic_write_text(tmp / "README.txt", _readme(rig, spec, layout, tex_geom, sheet_names))
            names = sorted(p.name for p in tmp.iterdir())
    finally:
        bar.close()
    return [out / n for n in names]


def _grid_doc(rig, spec: PrintSpec, layout: GoreLayout, tex_geom: tuple, model_h: int, beta0_deg: float) -> dict:
    from ..core.config import to_mapping

    h, w, dpp, dpi_t = tex_geom
    R, N = float(rig.radius_mm), int(spec.n_gores)
    rows, cols = layout.sheet_shape_px
    return {
        "pattern": {
            "rig": rig.name,
            "radius_mm": R,
            "deg_per_px": float(dpp),
            "width_px": int(w),
            "height_px": int(h),
            "dpi": float(dpi_t),
            "width_mm": float(w * MM_PER_INCH / dpi_t),
            "height_mm": float(h * MM_PER_INCH / dpi_t),
            "rows": "alpha 0..180 deg, texel centres at (i + 0.5) * deg_per_px",
            "columns": "beta 0..360 deg from +v towards +w",
            "encoding": "8-bit grey, sRGB (IEC 61966-2-1) of linear reflectance; PNG sRGB, gAMA, cHRM, pHYs",
        },
        "print": {
            "paper": spec.paper,
            "orientation": "landscape" if layout.landscape else "portrait",
            "sheet_width_mm": layout.sheet_w_mm,
            "sheet_height_mm": layout.sheet_h_mm,
            "sheet_width_px": int(cols),
            "sheet_height_px": int(rows),
            "dpi": float(spec.dpi),
            "margin_mm": layout.margin_mm,
            "sheets": int(layout.n_sheets),
            "gores": N,
            "gore_width_deg": 360.0 / N,
            "first_gore_beta_deg": float(beta0_deg % 360.0),
            "gore_length_mm": float(np.pi * R),
            "gore_max_width_mm": float(2 * np.pi * R / N),
            "cut_at_equator": bool(layout.split),
            "outline_mm": layout.outline_mm,
            "edge_excess_percent": float(100 * gore_edge_excess(N)),
            "projection": "sinusoidal gore: x = R sin(alpha) (beta - beta_c), y = R alpha "
            "(Snyder 1987, eqs. 30-1, 30-2)",
        },
        "model": {
            "files": ["ball.glb", "ball.obj", "ball.mtl", "ball.png"],
            "radius_mm": R,
            "frame": "rotor, mm: x = u (shaft), y = v, z = w",
            "meridians": int(spec.mesh_segments),
            "texture_width_px": int(2 * model_h),
            "texture_height_px": int(model_h),
            "uv": "s = beta / 360 deg, t = 1 - alpha / 180 deg (origin bottom-left)",
        },
        "grid": to_mapping(rig.grid),
    }


def _lines_csv(grid) -> str:
    table = pattern.line_table(grid)
    lines = ["family,index,angle_deg,code,reflectance,width_mm"]
    for k in range(1, grid.n_alpha_lines + 1):
        lines.append(
            f"alpha,{k},{k * grid.d_alpha_deg:.6g},{table.alpha_code[k]},"
            f"{table.alpha_reflectance[k]:.4f},{2 * table.alpha_half_width_mm[k]:.4f}"
        )
    for j in range(grid.n_beta_lines):
        lines.append(
            f"beta,{j},{j * grid.d_beta_deg:.6g},{table.beta_code[j]},"
            f"{table.beta_reflectance[j]:.4f},{2 * table.beta_half_width_mm[j]:.4f}"
        )
    return "\n".join(lines) + "\n"


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="px", unit_scale=True, file=sys.stderr, disable=None)
