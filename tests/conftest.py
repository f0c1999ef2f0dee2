"""Shared test settings.  Tolerances live in ``tolerances.py`` with a reason each."""

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
