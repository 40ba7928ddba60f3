"""``python -m politof_node.cli COMMAND ...``: the ``politof`` command by another name."""
import sys

from . import main

sys.exit(main())
