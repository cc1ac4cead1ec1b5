"""``python -m interlock``: the same command line as the ``interlock`` console command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
