"""`python -m service` is the `fathom` command (for environments without the script shim)."""

import sys

try:
    from service.cli import main
    code = main()
except KeyboardInterrupt:  # Ctrl-C before main() took over (while service.cli is imported)
    command = next((a for a in sys.argv[1:] if not a.startswith("-")), "")
    sys.stderr.write(f"fathom{' ' + command if command else ''}: interrupted\n")
    code = 130

raise SystemExit(code)
