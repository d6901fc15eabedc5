"""`python -m service` is the `fathom` command (for environments without the script shim)."""

from service.cli import main

raise SystemExit(main())
