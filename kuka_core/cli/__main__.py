"""`python -m kuka_core.cli …`: the same as the `kuka-lab` command."""

import sys

from kuka_core.cli import main

sys.exit(main())
