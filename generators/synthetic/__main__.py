"""``python -m generators.synthetic``: see generators.synthetic.cli."""

import sys

from generators.synthetic.cli import main

sys.exit(main())
