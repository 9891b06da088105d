"""``python -m mapweave``: the same entry point as the ``mapweave`` script."""

import sys

from mapweave.cli import main

if __name__ == "__main__":
    sys.exit(main())
