"""One place where random state is normalised (STYLE.md: no global RNG)."""

from __future__ import annotations

import numpy as np

__all__ = ["as_generator", "child_seed", "gaussian_fill", "RNGLike"]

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


def gaussian_fill(out: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Fill ``out`` in place with independent ``N(0, std**2)`` draws; returns ``out``.

    For the large noise buffers of the CIR simulator: torch's vectorised
    Box-Muller sampler is ~3x faster than numpy's ziggurat for float32.  It is
    seeded from ``rng`` (one draw), so the result is a deterministic function
    of the generator's state and does not depend on the number of threads.
    Box-Muller on 24-bit uniforms bounds ``|x|`` at ``5.77 std`` (probability
    ``8e-9`` per draw under a true Gaussian).

    Parameters
    ----------
    out : ndarray of float32 (the fast path) or float64, C-contiguous, writeable
    std : float
        Standard deviation (>= 0).
    rng : Generator
    """
    import torch  # lazily: ``import uwbml`` stays light

    if out.dtype not in (np.float32, np.float64) or not out.flags.c_contiguous or not out.flags.writeable:
        raise TypeError(
            f"gaussian_fill needs a writeable C-contiguous float32/float64 array, got {out.dtype} "
            f"(c_contiguous={out.flags.c_contiguous}, writeable={out.flags.writeable})"
        )
    if not std >= 0:
        raise ValueError(f"std must be >= 0, got {std}")
    gen = torch.Generator().manual_seed(int(rng.integers(0, 2**63 - 1)))
    if out.size:
        torch.from_numpy(out).normal_(0.0, float(std), generator=gen)
    return out
