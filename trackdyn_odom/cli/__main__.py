"""``python -m trackdyn_odom.cli``: the ``trackdyn-odom`` command."""
import sys

from . import main

sys.exit(main())
