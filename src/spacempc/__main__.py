"""``python -m spacempc``: the same command line as the ``spacempc`` console script."""

import sys

from spacempc.cli import main

if __name__ == "__main__":
    sys.exit(main())
