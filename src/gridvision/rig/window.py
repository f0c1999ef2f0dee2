"""A readout window of a sensor: the patent's partial readout of rows n..m and columns j..k."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Window"]


@dataclass(frozen=True)
class Window:
    """A readout window: rows ``row0..row1`` and columns ``col0..col1``, **inclusive** (the
    patent's rows n..m, columns j..k), in full-frame pixel indices."""

    row0: int
    row1: int
    col0: int
    col1: int

    def __post_init__(self):
        if self.row0 < 0 or self.col0 < 0 or self.row1 < self.row0 or self.col1 < self.col0:
            raise ValueError(
                f"window rows {self.row0}-{self.row1}, columns {self.col0}-{self.col1}: need 0 <= first <= last"
            )

    @classmethod
    def full(cls, width_px: int, height_px: int) -> Window:
        """The whole ``width_px`` x ``height_px`` sensor (width first, as sensors are named:
        192 x 165; for a numpy shape use :meth:`of_shape`)."""
        for name, v in (("width_px", width_px), ("height_px", height_px)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"Window.full: {name} = {v!r}: expected a whole number of pixels >= 1")
        return cls(0, int(height_px) - 1, 0, int(width_px) - 1)

    @classmethod
    def of_shape(cls, shape: tuple[int, int]) -> Window:
        """The whole frame of an image of numpy ``shape`` ``(rows, columns)``."""
        rows, cols = shape[:2]
        return cls.full(cols, rows)

    @classmethod
    def of_sensor(cls, camera) -> Window:
        """The whole frame of a :class:`gridvision.rig.camera.Camera` (or a sensor spec)."""
        return cls.full(camera.width_px, camera.height_px)

    @classmethod
    def parse(cls, text: str) -> Window:
        """Parse ``"n-m:j-k"`` (rows n..m, columns j..k, inclusive)."""
        try:
            rows, cols = text.split(":")
            r0, r1 = (int(x) for x in rows.split("-"))
            c0, c1 = (int(x) for x in cols.split("-"))
        except ValueError:
            raise ValueError(f"window {text!r}: expected ROWS:COLS as n-m:j-k, e.g. 41-123:48-143") from None
        return cls(r0, r1, c0, c1)

    def check_fits(self, width_px: int, height_px: int, what: str = "window") -> Window:
        """The window itself if it lies on a ``width_px`` x ``height_px`` sensor, else ValueError naming ``what``."""
        if self.row1 >= height_px or self.col1 >= width_px:
            raise ValueError(
                f"{what} rows {self.row0}-{self.row1}, columns {self.col0}-"
                f"{self.col1} exceeds the {width_px} x {height_px} sensor"
            )
        return self

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, columns)`` of the window, as a numpy image's shape."""
        return (self.row1 - self.row0 + 1, self.col1 - self.col0 + 1)

    @property
    def slices(self) -> tuple[slice, slice]:
        """Row and column slices of the window in a full-frame array."""
        return slice(self.row0, self.row1 + 1), slice(self.col0, self.col1 + 1)

    def __str__(self) -> str:
        return f"{self.row0}-{self.row1}:{self.col0}-{self.col1}"
