"""``python -m app``: the companion app itself (the same as ``hrc-auv run``)."""

import sys

from app.main import main

sys.exit(main())
