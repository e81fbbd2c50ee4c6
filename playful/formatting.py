"""How numbers and option values are written in tables, reports and ``--help``, in one place.

``fixed`` prints every figure of ``play eval``, the demo report and the experiment report.
``comma_list`` and ``byte_size`` spell a config field's default the way its flag takes it,
so ``play ... --help`` shows the dataclass's default rather than a copy of it.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["MISSING", "byte_size", "comma_list", "fixed"]

MISSING = "—"  # a figure that could not be computed: no samples, or an arm that is n/a

_DECIMAL_UNITS = (("GB", 10**9), ("MB", 10**6), ("KB", 10**3))


def fixed(value: float | None, digits: int = 3, missing: str = MISSING) -> str:
    """``value`` with ``digits`` decimals (0.12345 -> '0.123'), or ``missing`` for None."""
    return missing if value is None else f"{value:.{digits}f}"


def comma_list(values: Iterable[object]) -> str:
    """A tuple as a comma-separated flag value: ('a', 'b') -> 'a,b', (0.25, 1.0) -> '0.25,1', () -> ''."""
    return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)


def byte_size(n: int) -> str:
    """A byte count in the largest decimal unit that divides it: 256_000_000 -> '256MB', 1500 -> '1500'.

    ``shards.config.parse_bytes`` reads every result back to ``n``.
    """
    for unit, size in _DECIMAL_UNITS:
        if n and n % size == 0:
            return f"{n // size}{unit}"
    return str(n)
