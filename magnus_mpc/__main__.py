"""``python -m magnus_mpc`` runs the CLI."""

import sys

from magnus_mpc.cli import main

sys.exit(main())
