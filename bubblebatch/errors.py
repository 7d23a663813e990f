"""Errors that carry one clear line for the user, and the exit codes every command returns.

Bottom of the package's layers: every other module may import from here, and this imports nothing of
the package.
"""

from __future__ import annotations

EXIT_OK = 0          # done
EXIT_ERROR = 1       # an unexpected error (traceback with -v)
EXIT_BAD_INPUT = 2   # bad input: a shot, a path, an option (one line per problem, no traceback)
EXIT_STOPPED = 3     # stopped by SIGINT/SIGTERM after a checkpoint; `resume` continues it
EXIT_GUARD = 4       # stopped by the substep guard (a collapsing time step) after a checkpoint of the last good frame
EXIT_FAILED = 5      # failed: the simulation diverged past its retries, or an output could not be written


class ReportedError(Exception):
    """An error whose message is printed as is (one line each) and which exits with ``exit_code``."""

    exit_code = EXIT_ERROR


class UserError(ReportedError):
    """Bad input: the message is printed as is and the process exits with ``exit_code``."""

    exit_code = EXIT_BAD_INPUT


class GuardStopped(ReportedError):
    """The substep guard stopped the run: a frame took more than solver.max_substeps, or dt fell below
    solver.min_dt; the last good frame is checkpointed."""

    exit_code = EXIT_GUARD


class RunFailed(ReportedError):
    """The run failed: divergence past solver.retries, or a write refused by the disk (full, read-only,
    permission)."""

    exit_code = EXIT_FAILED
