"""Shared test settings.  Tolerances live in ``tolerances.py`` with a reason each; independent
reference geometry in ``_geometry.py``."""

import os
import sys

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
sys.path.insert(0, os.path.dirname(__file__))


def pytest_collection_modifyitems(config, items):
    """The heavy (``slow``) tests first (the examples' pages, the longest, before them), in their
    collection order, then the rest: pytest-xdist
    hands tests out in this order, so the long ones start while the short ones can still fill
    the other workers' time, instead of one worker finishing a long test alone at the end."""

    def order(item):
        if item.get_closest_marker("slow") is None:
            return 2
        return 0 if item.nodeid.startswith("tests/test_examples.py") else 1  # the longest: a page each

    items.sort(key=order)
