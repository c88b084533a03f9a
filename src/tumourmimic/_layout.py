"""Named slots of the packed float64 arrays that the compiled kernels index.

A kernel reads its parameter and state arrays through module-level integer constants
(numba freezes them into the compiled code). A :class:`Slots` counter hands those
constants out in declaration order, so a block's size is the number of names declared in
it and no offset is ever written by hand::

    _cyl = Slots("TC_")
    TC_AREA_A = _cyl()      # m^2, piston area of chamber A
    TC_AREA_B = _cyl()      # m^2
    N_TC = _cyl.size

A block of several cylinders or valves sits at ``start + N_TC * i``; a slot may span
several entries (``_diag(3)``). Each block has its own prefix, unique across the kernel
modules; :func:`block_names` lists a block's constants from a module's namespace, which is
how the tests check names, prefixes, sizes and that every packer fills every slot.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["Slots", "block_names"]


class Slots:
    """Consecutive indices of one named block of a packed array.

    Parameters
    ----------
    prefix : str
        The prefix every constant of the block starts with, e.g. ``"TC_"``.
    """

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        #: Width of each slot, in declaration order.
        self.widths: list[int] = []

    def __call__(self, width: int = 1) -> int:
        """The index of the next slot, ``width`` entries wide."""
        if width < 1:
            raise ValueError(f"a slot needs at least one entry, got {width}")
        start = self.size
        self.widths.append(width)
        return start

    @property
    def size(self) -> int:
        """Entries in the block (the sum of the slot widths)."""
        return sum(self.widths)

    def __repr__(self) -> str:
        return f"Slots({self.prefix!r}, size={self.size})"


def block_names(namespace: Mapping[str, object], slots: Slots) -> dict[str, int]:
    """The integer constants of ``namespace`` whose name starts with the block's prefix."""
    return {name: value for name, value in namespace.items()
            if name.startswith(slots.prefix) and isinstance(value, int)
            and not isinstance(value, bool)}
