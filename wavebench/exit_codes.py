"""Exit statuses of every `wavebench` command (docs/cli.md, "Exit status"); commands raise
``typer.Exit(exit_codes.X)`` with these names, never a bare number."""

from __future__ import annotations

#: Success.
OK = 0
#: The command ran and what it reports failed: a run rejected or failed, an error it names.
FAILED = 1
#: A usage error: an unknown option, a missing or invalid argument (click's own status).
USAGE = 2
#: A wait ran out before the runs it waited for were settled (e.g. ``submit --wait``).
TIMEOUT = 3
