"""Errors raised on bad raw input."""

from __future__ import annotations

from pathlib import Path


class RawDataError(ValueError):
    """A raw recording that cannot be converted.

    The message always names the file and the field, what was expected and what was found,
    so that a user can fix or skip the file (`feelworld-convert --skip-bad`).
    """

    def __init__(self, file: str | Path, field: str, expected: str, found: str, hint: str | None = None):
        self.file = str(file)
        self.field = field
        self.expected = expected
        self.found = found
        self.hint = hint
        msg = f"{self.file}: field '{field}': expected {expected}, found {found}"
        if hint:
            msg += f". {hint}"
        super().__init__(msg)

    def __reduce__(self):  # picklable across worker processes
        return (RawDataError, (self.file, self.field, self.expected, self.found, self.hint))
