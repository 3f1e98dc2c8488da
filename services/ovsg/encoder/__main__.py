"""``python -m ovsg.encoder`` = ``ovsg encoder``."""

import sys

from ..cli import main

raise SystemExit(main(["encoder", *sys.argv[1:]]))
