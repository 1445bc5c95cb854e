"""`python -m fuzz`: the campaign (see fuzz.runner)."""

import sys

from fuzz.runner import main

sys.exit(main())
