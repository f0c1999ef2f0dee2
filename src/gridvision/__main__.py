"""``python -m gridvision ARGS``: the ``gridvision`` command (:func:`gridvision.cli.main`), for a
Python without the installed console script on its PATH."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
