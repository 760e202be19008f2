"""One place where random state is normalised (STYLE.md: no global RNG)."""

from __future__ import annotations

import numpy as np

__all__ = ["as_generator", "child_seed", "RNGLike"]

RNGLike = np.random.Generator | int | np.random.SeedSequence | None


def as_generator(rng: RNGLike = None) -> np.random.Generator:
    """Return a ``numpy.random.Generator`` for ``rng``.

    Parameters
    ----------
    rng : Generator, int, SeedSequence or None
        An existing generator is returned unchanged (so draws continue its
        stream); an int or SeedSequence seeds a new PCG64 generator; ``None``
        gives fresh OS entropy (non-reproducible, for interactive use only).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer, np.random.SeedSequence)):
        return np.random.default_rng(rng)
    raise TypeError(
        f"rng must be a numpy Generator, an int seed, a SeedSequence or None; got {type(rng).__name__}"
    )


def child_seed(seed: int, *keys: int | str) -> np.random.SeedSequence:
    """Deterministic independent stream for ``(seed, *keys)``, e.g. per shard.

    String keys are hashed stably (not with Python's salted ``hash``).
    """
    words: list[int] = [int(seed)]
    for k in keys:
        if isinstance(k, str):
            words.extend(k.encode("utf-8"))
            words.append(0x5EED)
        else:
            words.append(int(k))
    return np.random.SeedSequence(words)
