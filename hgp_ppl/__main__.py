"""``python -m hgp_ppl``: the ``hgp-ppl`` command line."""

import sys

from .cli import main

sys.exit(main())
