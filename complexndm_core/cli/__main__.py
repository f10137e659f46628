"""``python -m complexndm_core.cli``: the ``complexndm`` command."""
import sys

from complexndm_core.cli import main

sys.exit(main())
