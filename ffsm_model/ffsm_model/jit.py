"""The project's one numba set-up: where the compiled machine code is cached and how a kernel is
compiled (pure, no rclpy).

    from ffsm_model.jit import AVAILABLE, jit

    @jit
    def kernel(x): ...

``jit`` is ``numba.njit(cache=True, fastmath=False, nogil=True)``: IEEE arithmetic (no reassociation,
no fused multiply-add contraction), so a kernel written in the numpy reference's summation order
agrees with it to rounding. The cache lives in the virtual environment,
``<sys.prefix>/numba_cache``, unless ``NUMBA_CACHE_DIR`` says otherwise: the first process after
an install compiles (``./ffsm`` does it right after installing), later ones load the machine code.

``AVAILABLE`` is False when numba cannot be imported; ``jit`` then returns the Python function, and
the callers (the controller's ``kernels``, the plant's ``plant_kernel``) use their numpy path.
"""
from __future__ import annotations

import os
import sys

__all__ = ['AVAILABLE', 'jit']

os.environ.setdefault('NUMBA_CACHE_DIR', os.path.join(sys.prefix, 'numba_cache'))

try:
    import numba as _nb
    AVAILABLE = True
except ImportError:                                   # the numpy reference is used instead
    _nb = None
    AVAILABLE = False


def jit(f):
    """Compile ``f`` in nopython mode (cached on disk), or return it unchanged without numba."""
    return _nb.njit(cache=True, fastmath=False, nogil=True)(f) if AVAILABLE else f
