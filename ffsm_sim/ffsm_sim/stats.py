"""Rolling timing statistics of the simulator's realtime mode (pure: no ROS).

``Window`` keeps the newest ``size`` samples [ms] (command latencies, tick intervals) and gives the
``/diagnostics`` values ``<name>_n``, ``<name>_p50_ms``, ``<name>_p99_ms``, ``<name>_max_ms``
(empty strings while there is no sample).
"""
from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ['Window']


class Window:
    def __init__(self, size: int) -> None:
        self._d: deque[float] = deque(maxlen=size)

    def add(self, ms: float) -> None:
        self._d.append(float(ms))

    def __len__(self) -> int:
        return len(self._d)

    def values(self, name: str) -> dict[str, str]:
        """``{name}_n``, ``{name}_p50_ms``, ``{name}_p99_ms``, ``{name}_max_ms`` as diagnostics text."""
        a = np.fromiter(self._d, float) if self._d else np.zeros(0)
        out = {f'{name}_n': str(a.size)}
        for key, q in (('p50', 50), ('p99', 99)):
            out[f'{name}_{key}_ms'] = f'{np.percentile(a, q):.3f}' if a.size else ''
        out[f'{name}_max_ms'] = f'{a.max():.3f}' if a.size else ''
        return out
