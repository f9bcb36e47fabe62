"""Errors the cleaning engine raises on purpose, each naming the part of the input that is wrong."""

from __future__ import annotations


class CleaningError(Exception):
    """Base class for every deliberate cleaning error."""


class SpecError(CleaningError):
    """A cleaning spec is invalid; `where` is a path into the spec such as ``constraints[2].fd``."""

    def __init__(self, where: str, message: str) -> None:
        super().__init__(f"{where}: {message}")
        self.where = where
        self.message = message


class CompileError(CleaningError):
    """A program cannot be turned into SQL as it stands (for example it needs data-dependent inlining first)."""
