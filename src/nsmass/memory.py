"""The memory budget: every command estimates what it will allocate *before* building
anything and refuses with a :class:`~nsmass.errors.MemoryBudgetError` that names the
knob, instead of being killed by the kernel half-way.

The budget is ``NSMASS_MEMORY_BUDGET`` (bytes) or half the machine's physical memory.
Estimates are deliberately simple upper bounds of the dominant arrays (float64); each
caller documents what it counts.
"""

import math
import os

from .errors import InputError, MemoryBudgetError

__all__ = ["memory_budget", "require_memory", "GiB"]

GiB = 2**30


def memory_budget():
    """Bytes nsmass may use: ``NSMASS_MEMORY_BUDGET`` (bytes) or half the physical memory."""
    env = os.environ.get("NSMASS_MEMORY_BUDGET")
    if env:
        try:
            value = float(env)
        except ValueError as exc:
            raise InputError(f"NSMASS_MEMORY_BUDGET must be a number of bytes, got {env!r}") from exc
        if not math.isfinite(value):
            raise InputError(f"NSMASS_MEMORY_BUDGET must be a finite number of bytes, got {env!r} (unset it for half "
                             "the RAM)")
        value = int(value)
        if value <= 0:
            raise InputError(f"NSMASS_MEMORY_BUDGET must be > 0 bytes, got {env!r}")
        return value
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2)
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 8 * GiB


def require_memory(need, what, advice, budget=None):
    """Raise :class:`MemoryBudgetError` when ``need`` bytes exceed the budget.

    ``what``: what would be built ("a 2000000x2000000 simulation grid"); ``advice``: the
    knob to turn ("lower --npix").
    """
    budget = memory_budget() if budget is None else budget
    if need > budget:
        raise MemoryBudgetError(
            f"{what} needs ~{need / GiB:.3g} GiB, over the memory budget of {budget / GiB:.3g} GiB "
            f"(NSMASS_MEMORY_BUDGET): {advice}")
    return need
