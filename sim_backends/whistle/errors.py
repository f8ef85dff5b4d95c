"""The one exception the interpreter uses internally: a command failed with an EC code."""

from __future__ import annotations

from drivers.elmo.codes import error_meaning


class CommandError(Exception):
    """A command failed; ``code`` is the EC value the drive reports."""

    def __init__(self, code: int, detail: str = "") -> None:
        self.code = int(code)
        self.detail = detail
        super().__init__(f"EC {code} ({error_meaning(code)}){': ' + detail if detail else ''}")
