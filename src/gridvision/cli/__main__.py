"""``python -m gridvision.cli ARGS``: the same program as ``gridvision`` and ``python -m gridvision``."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
