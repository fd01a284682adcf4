"""How much memory this machine has: the yardstick of the checks that refuse, before the work,
what would not fit (samples to draw, HDF5 datasets to read)."""

from __future__ import annotations

__all__ = ["physical_memory"]


def physical_memory() -> float | None:
    """Bytes of physical memory, or None where the system does not say (not POSIX)."""
    import os

    try:
        return float(os.sysconf("SC_PAGE_SIZE")) * float(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None
