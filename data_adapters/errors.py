"""Input errors raised at the boundaries (adapters, prediction reader).

Every error names the file, and where it applies the row (0-based, within that file or table)
and the field, so a user can find the bad value without a debugger.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input data: names the file, row and field where known."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        row: int | None = None,
        field: str | None = None,
    ) -> None:
        self.file = file
        self.row = row
        self.field = field
        self.detail = message
        where = []
        if file is not None:
            where.append(str(file))
        if row is not None:
            where.append(f"row {row}")
        if field is not None:
            where.append(f"field '{field}'")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)
