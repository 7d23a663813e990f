"""Problems in a shot file, each one line ``file: section.key: what (got …)`` (exit code 2, no traceback)."""

from __future__ import annotations

from ..errors import UserError


class ShotError(UserError):
    """One or more problems in a shot file; each problem is one line ``file: section.key: what (got …)``."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))
