"""``python -m curation``: the same command line as the ``curation`` console script."""

import sys

from curation.cli import entry

if __name__ == "__main__":
    sys.exit(entry())
