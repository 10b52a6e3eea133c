"""Errors a user can act on: each carries the cause and the fix, and maps to an exit code."""

from __future__ import annotations

EXIT_OK = 0
EXIT_STAGE_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class UserFacingError(Exception):
    """An error shown to the user as one paragraph: what went wrong and what to do about it."""

    exit_code = EXIT_STAGE_FAILED

    def __init__(self, cause: str, fix: str = "") -> None:
        super().__init__(cause)
        self.cause = cause
        self.fix = fix

    def paragraph(self) -> str:
        return f"{self.cause} {self.fix}".strip()


class InputError(UserFacingError):
    """The input (a file, a folder, a parameter) cannot be used as given."""

    exit_code = EXIT_BAD_INPUT


class StageFailed(UserFacingError):
    """A stage ran and failed; its log holds the details."""

    exit_code = EXIT_STAGE_FAILED


class WorkdirLocked(UserFacingError):
    """Another live run holds the work directory."""

    exit_code = EXIT_BAD_INPUT
