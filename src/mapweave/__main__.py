"""``python -m mapweave``: the same entry point as the ``mapweave`` script."""

import sys

from mapweave.cli import entry

if __name__ == "__main__":
    sys.exit(entry())
