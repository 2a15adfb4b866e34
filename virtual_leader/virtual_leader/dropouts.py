"""Communication-failure (CF) injection of the virtual leader: dropout windows, random drops, noise.

A *tick* is one publish slot of the leader, numbered ``k = 0, 1, ...`` at time ``t_k`` [s]. Whether
the link is up at tick k is a pure function of the schedule, ``k`` and ``t_k``:

- **Windows** ``[start, end)`` [s]: tick k is dropped iff ``start <= t_k < end``, compared in integer
  nanoseconds (``round(t * 1e9)``) so that a tick exactly at ``start`` is the first missing message and
  the last tick strictly before ``end`` the last missing one; a tick exactly at ``end`` is delivered.
- **Random** (seeded, on top of the windows): ``bernoulli`` drops each message with probability
  ``p``; ``gilbert_elliott`` is a two-state Markov chain (good -> bad with ``p_gb`` per tick, bad ->
  good with ``p_bg``) that loses a message with ``loss_good`` in the good and ``loss_bad`` in the bad
  state; the chain starts in its stationary distribution (redrawn every BLOCK = 4096 ticks, which
  bounds the cost of any decision), so the expected loss rate is
  ``(p_bg loss_good + p_gb loss_bad) / (p_gb + p_bg)`` from the first tick on.

The random numbers of tick k come from ``numpy.random.Generator(PCG64(SeedSequence(seed,
spawn_key=(stream, k // BLOCK))))``: a decision depends only on (seed, k), never on wall time, the
order in which ticks are asked for, or how many were asked before. Measurement noise uses its own
stream per tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ffsm_model.paramspec import ParamSpec, validate_params
from ffsm_model.errors import ConfigError

__all__ = ['DropoutSchedule', 'Decision', 'RANDOM_MODELS', 'DROPOUT_SPECS', 'RANDOM_SPECS',
           'dropouts_from_dict', 'dropouts_to_dict', 'noise_offsets', 'uniforms', 'to_ns']

BLOCK = 4096
_STREAM_LOSS, _STREAM_TRANSITION, _STREAM_INIT, _STREAM_NOISE = 1, 2, 3, 4
RANDOM_MODELS = ('none', 'bernoulli', 'gilbert_elliott')


_NS_LIMIT = 2.0 ** 62          # clip [ns]: ~146 years, keeps int64 arithmetic safe


def _clip_ns(t_ns: int) -> int:
    return int(max(-_NS_LIMIT, min(_NS_LIMIT, t_ns)))


def to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (rounded), the resolution of ROS stamps."""
    return int(round(float(t) * 1e9))


def uniforms(seed: int, stream: int, k0: int, n: int) -> np.ndarray:
    """Uniform [0, 1) numbers of ticks ``k0 .. k0+n-1`` of ``stream``: (n,), a pure function of the
    arguments (ticks are drawn in blocks of BLOCK, each block from its own SeedSequence)."""
    out = np.empty(n)
    k, i = k0, 0
    while i < n:
        b, off = divmod(k, BLOCK)
        blk = _block(seed, stream, b)
        m = min(BLOCK - off, n - i)
        out[i:i + m] = blk[off:off + m]
        i += m
        k += m
    return out


def _block(seed: int, stream: int, b: int) -> np.ndarray:
    ss = np.random.SeedSequence(seed, spawn_key=(stream, b))
    return np.random.Generator(np.random.PCG64(ss)).random(BLOCK)


@dataclass(frozen=True)
class Decision:
    """Whether tick k gets through, and if not why (``window`` or ``random``)."""
    link_up: bool
    reason: str = ''


@dataclass(eq=False)
class DropoutSchedule:
    """Deterministic windows plus an optional seeded random model (see the module docstring).

    Attributes:
        windows: ((start, end), ...) [s], end > start.
        model: ``none``, ``bernoulli`` or ``gilbert_elliott``.
        p: Bernoulli drop probability per message.
        p_gb, p_bg: Gilbert-Elliott transition probabilities per tick (good -> bad, bad -> good).
        loss_good, loss_bad: Gilbert-Elliott loss probability in each state.
        seed: seed of the random model (int >= 0).
    """
    windows: tuple[tuple[float, float], ...] = ()
    model: str = 'none'
    p: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0
    seed: int = 0
    _win_ns: np.ndarray = field(init=False, repr=False)
    _ge_cache: dict[int, np.ndarray] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        self._win_ns = np.array([(_clip_ns(to_ns(a)), _clip_ns(to_ns(b))) for a, b in self.windows],
                                dtype=np.int64).reshape(-1, 2)

    # ------------------------------------------------------------------ deterministic windows
    def in_window(self, t: float | np.ndarray) -> np.ndarray | bool:
        """True where ``start <= t < end`` for some window (t [s], compared in integer ns)."""
        t_ns = np.rint(np.clip(np.asarray(t, dtype=float), -_NS_LIMIT * 1e-9, _NS_LIMIT * 1e-9) * 1e9).astype(np.int64)
        w = self._win_ns
        hit = ((t_ns[..., None] >= w[:, 0]) & (t_ns[..., None] < w[:, 1])).any(axis=-1)
        return bool(hit) if hit.ndim == 0 else hit

    # ------------------------------------------------------------------ random model
    @property
    def stationary_loss_rate(self) -> float:
        """Expected fraction of messages lost by the random model alone."""
        if self.model == 'bernoulli':
            return self.p
        if self.model == 'gilbert_elliott':
            s = self.p_gb + self.p_bg
            pi_bad = self.p_gb / s if s > 0 else 0.0
            return (1 - pi_bad) * self.loss_good + pi_bad * self.loss_bad
        return 0.0

    def _ge_block_states(self, b: int) -> np.ndarray:
        """Bad-state indicator (BLOCK,) of the Gilbert-Elliott chain for the ticks of block b.

        The chain starts each block in a state drawn from its stationary distribution (its own
        stream), so a decision costs at most one block whatever k is (a /clock jump to a huge time
        cannot stall the node) and the loss rate is stationary everywhere; correlation is cut only at
        block boundaries (every BLOCK ticks, 41 s at 100 Hz).
        """
        if b in self._ge_cache:
            return self._ge_cache[b]
        s = self.p_gb + self.p_bg
        pi_bad = self.p_gb / s if s > 0 else 0.0
        state = int(_block(self.seed, _STREAM_INIT, b)[0] < pi_bad)
        u = _block(self.seed, _STREAM_TRANSITION, b)
        states = np.empty(BLOCK, dtype=bool)
        states[0] = state
        for i in range(1, BLOCK):
            state = int(u[i] < self.p_gb) if state == 0 else int(u[i] >= self.p_bg)
            states[i] = state
        if len(self._ge_cache) > 8:
            self._ge_cache.clear()
        self._ge_cache[b] = states
        return states

    def random_drop(self, k: int | np.ndarray) -> np.ndarray | bool:
        """True where the random model drops the message of tick k (k >= 0; k < 0 is never dropped)."""
        kk = np.asarray(k, dtype=np.int64)
        scalar = kk.ndim == 0
        kk = kk.reshape(-1)
        out = np.zeros(kk.shape, dtype=bool)
        if self.model != 'none' and kk.size:
            ok = kk >= 0
            for b in np.unique(kk[ok] // BLOCK):
                sel = ok & (kk // BLOCK == b)
                off = kk[sel] - b * BLOCK
                u = _block(self.seed, _STREAM_LOSS, int(b))[off]
                if self.model == 'bernoulli':
                    out[sel] = u < self.p
                else:
                    bad = self._ge_block_states(int(b))[off]
                    out[sel] = u < np.where(bad, self.loss_bad, self.loss_good)
        return bool(out[0]) if scalar else out

    # ------------------------------------------------------------------ combined
    def decide(self, k: int, t: float) -> Decision:
        """Link state of tick ``k`` at time ``t`` [s] (windows first, then the random model)."""
        if self.in_window(t):
            return Decision(False, 'window')
        if self.random_drop(k):
            return Decision(False, 'random')
        return Decision(True)

    def link_up(self, k: int | np.ndarray, t: float | np.ndarray) -> np.ndarray | bool:
        """Vectorised: True where tick k at time t [s] is delivered."""
        up = ~np.asarray(self.in_window(t)) & ~np.asarray(self.random_drop(k))
        return bool(up) if up.ndim == 0 else up


def noise_offsets(seed: int, k: int, std: float, shape: Sequence[int]) -> np.ndarray:
    """Seeded Gaussian measurement noise [m] for the poses published at tick k (0 if std == 0)."""
    if std <= 0.0:
        return np.zeros(tuple(shape))
    ss = np.random.SeedSequence(seed, spawn_key=(_STREAM_NOISE, int(k) & 0xFFFFFFFFFFFF))
    return np.random.Generator(np.random.PCG64(ss)).normal(0.0, std, tuple(shape))


# ----------------------------------------------------------------------------------------- from dict
_PROB = dict(min=0.0, max=1.0)
RANDOM_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    'none': (),
    'bernoulli': (ParamSpec('p', 'float', 0.05, 'drop probability per message', **_PROB),),
    'gilbert_elliott': (
        ParamSpec('p_gb', 'float', 0.01, 'good -> bad transition probability per tick', **_PROB),
        ParamSpec('p_bg', 'float', 0.2, 'bad -> good transition probability per tick', **_PROB),
        ParamSpec('loss_good', 'float', 0.0, 'loss probability in the good state', **_PROB),
        ParamSpec('loss_bad', 'float', 1.0, 'loss probability in the bad state', **_PROB)),
}
DROPOUT_SPECS = (ParamSpec('seed', 'int', 0, 'seed of the random model', min=0),)


def _windows(value: Any, where: str) -> list[list[float]]:
    if value is None:
        return []
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ConfigError(where, 'expected a list of [start, end] pairs [s]', value)
    out = []
    for i, w in enumerate(value):
        if isinstance(w, (str, bytes)) or not isinstance(w, Sequence) or len(w) != 2:
            raise ConfigError(f'{where}[{i}]', 'expected a [start, end] pair [s]', w)
        if any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in w):
            raise ConfigError(f'{where}[{i}]', 'expected two finite numbers', w)
        a, b = float(w[0]), float(w[1])
        if not b > a:
            raise ConfigError(f'{where}[{i}]', 'end must be after start', w)
        out.append([a, b])
    return out


def dropouts_to_dict(d: Mapping[str, Any] | None, where: str = 'dropouts') -> dict[str, Any]:
    """Validated canonical form: ``{'windows': [[a, b], ...], 'random': {'model': ..., ...}, 'seed': s}``.

    ``random`` may be omitted (no random drops) or given as ``{'model': 'bernoulli', 'p': 0.05}`` /
    ``{'model': 'gilbert_elliott', 'p_gb': .., 'p_bg': .., 'loss_good': .., 'loss_bad': ..}``.
    """
    if d is None:
        d = {}
    if not isinstance(d, Mapping):
        raise ConfigError(where, 'expected a mapping with windows / random / seed', d)
    d = dict(d)
    windows = _windows(d.pop('windows', None), f'{where}.windows')
    rnd = d.pop('random', None)
    rest = validate_params(DROPOUT_SPECS, d, prefix=where + '.')
    if rnd is None:
        rnd = {'model': 'none'}
    if not isinstance(rnd, Mapping):
        raise ConfigError(f'{where}.random', 'expected a mapping with a model key', rnd)
    rnd = dict(rnd)
    model = rnd.pop('model', 'none')
    if model not in RANDOM_SPECS:
        raise ConfigError(f'{where}.random.model', 'must be one of ' + ', '.join(RANDOM_MODELS), model)
    r = {'model': model}
    r.update(validate_params(RANDOM_SPECS[model], rnd, prefix=f'{where}.random.'))
    return {'windows': windows, 'random': r, 'seed': rest['seed']}


def dropouts_from_dict(d: Mapping[str, Any] | None, where: str = 'dropouts') -> DropoutSchedule:
    """Build the schedule from its scenario dict (see :func:`dropouts_to_dict`); errors name the key."""
    c = dropouts_to_dict(d, where)
    r = dict(c['random'])
    model = r.pop('model')
    return DropoutSchedule(windows=tuple((a, b) for a, b in c['windows']), model=model, seed=c['seed'], **r)
