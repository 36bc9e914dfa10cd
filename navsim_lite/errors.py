"""Errors the CLI reports as one clear line (no traceback) with a non-zero exit."""

from __future__ import annotations

from data_adapters.errors import InputError


class RunError(RuntimeError):
    """A run that cannot produce honest results (zero observations, mismatched settings...)."""


USER_ERRORS = (InputError, RunError)
