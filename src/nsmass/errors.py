"""Exceptions with messages that name the problem and the knob to turn."""

__all__ = ["NsmassError", "InputError", "IllConditionedError", "MemoryBudgetError"]


class NsmassError(Exception):
    """Base class of every error nsmass raises on purpose."""


class InputError(NsmassError, ValueError):
    """Bad user input: non-finite pixels, non-positive variance, lens off the field..."""


class IllConditionedError(NsmassError, ArithmeticError):
    """The normal matrix ``L^T W L`` cannot be factorised reliably."""


class MemoryBudgetError(NsmassError, MemoryError):
    """A requested design matrix would not fit in the memory budget."""
