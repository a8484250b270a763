"""Small vector helpers for the backends' inner loops."""

from __future__ import annotations

import numpy as np

__all__ = ["cross"]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (3 components), broadcast.

    ``np.cross`` without its overhead: its argument handling costs ~20× this on single
    3-vectors (a contact row's), and more than the products on stacks of them.
    """
    if a.ndim == 1 and b.ndim == 1:
        # Components as numpy scalars: indexing with ``...`` would make 0-d arrays, each
        # product then an array operation (4× slower on single vectors).
        return np.array(
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
        )
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)
