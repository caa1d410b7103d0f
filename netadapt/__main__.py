"""`python -m netadapt ...`: the same as the `netadapt` command."""

import sys

from netadapt.app.cli import main

sys.exit(main())
