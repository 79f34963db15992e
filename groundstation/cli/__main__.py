"""``python -m groundstation.cli``: the ``swarm`` command."""
import sys

from . import main

sys.exit(main())
