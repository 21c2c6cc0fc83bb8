"""``python -m toothseg ...``: the same command line as ``toothseg ...``."""

import sys

from .cli import main

sys.exit(main())
