"""``python -m ovsg.encoder`` = ``ovsg encoder``."""

from .cli import main

raise SystemExit(main())
