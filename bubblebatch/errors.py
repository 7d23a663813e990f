"""Errors that carry one clear line for the user, and the exit codes every command returns.

Bottom of the package's layers: every other module may import from here, and this imports nothing of
the package.
"""

from __future__ import annotations

EXIT_OK = 0          # done
EXIT_ERROR = 1       # an unexpected error (traceback with -v)
EXIT_BAD_INPUT = 2   # bad input: a shot, a path, an option (one line per problem, no traceback)
EXIT_STOPPED = 3     # stopped by SIGINT/SIGTERM after a checkpoint; `resume` continues it


class UserError(Exception):
    """Bad input: the message is printed as is and the process exits with ``exit_code``."""

    exit_code = EXIT_BAD_INPUT
