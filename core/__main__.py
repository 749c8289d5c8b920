"""``python -m novelmap``: the ``novelmap`` command."""

from novelmap.cli import main

raise SystemExit(main())
