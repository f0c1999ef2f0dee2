"""Shared test settings.  Tolerances live in ``tolerances.py`` with a reason each; independent
reference geometry in ``_geometry.py``."""

import os
import sys

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
sys.path.insert(0, os.path.dirname(__file__))
