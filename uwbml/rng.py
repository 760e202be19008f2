"""One place where random state is normalised (STYLE.md: no global RNG).

The simulator's large noise buffers are drawn by :func:`gaussian_fill` on one of two
backends (:data:`NOISE_BACKENDS`): ``"torch"`` (torch's vectorised Box-Muller, about 3x numpy
for float32; the ``[torch]`` extra) or ``"numpy"`` (numpy's ziggurat, always available).
:func:`noise_backend` picks ``$UWBML_NOISE_BACKEND`` if set, else torch when it is installed,
else numpy.  Each backend is deterministic per seed and thread count, and both consume the
same single draw from the caller's generator, so every other random number of a simulation is
the same on both; the noise itself differs, so the backend is recorded with the output (the
shard manifest's ``noise_backend``).
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np

from .errors import InvalidTypeError, InvalidValueError

__all__ = ["NOISE_BACKENDS", "RNGLike", "as_generator", "child_seed", "gaussian_fill", "noise_backend"]

#: backends of :func:`gaussian_fill`
NOISE_BACKENDS = ("torch", "numpy")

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
    raise InvalidTypeError(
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


def noise_backend(requested: str | None = None) -> str:
    """The noise backend to use: ``requested``, else ``$UWBML_NOISE_BACKEND``, else ``"torch"``
    when torch is installed, else ``"numpy"``.

    Raises
    ------
    ConfigError
        An unknown backend, or ``"torch"`` asked for without torch installed.
    """
    from .errors import ConfigError

    name = requested or os.environ.get("UWBML_NOISE_BACKEND") or None
    has_torch = importlib.util.find_spec("torch") is not None
    if name is None:
        return "torch" if has_torch else "numpy"
    if name not in NOISE_BACKENDS:
        raise ConfigError(f"noise backend {name!r} is not one of {', '.join(NOISE_BACKENDS)} "
                          "(UWBML_NOISE_BACKEND or noise_backend=)")
    if name == "torch" and not has_torch:
        raise ConfigError("noise backend 'torch' needs torch: pip install 'uwbml[torch]' "
                          "(or UWBML_NOISE_BACKEND=numpy)")
    return name


def gaussian_fill(out: np.ndarray, std: float, rng: np.random.Generator, backend: str | None = None) -> np.ndarray:
    """Fill ``out`` in place with independent ``N(0, std**2)`` draws; returns ``out``.

    For the large noise buffers of the CIR simulator.  One integer is drawn from ``rng`` and
    seeds the backend's own generator (:func:`noise_backend`), so the result is a deterministic
    function of the generator's state and the backend, and does not depend on the number of
    threads.  torch's Box-Muller on 24-bit uniforms bounds ``|x|`` at ``5.77 std``
    (probability ``8e-9`` per draw under a true Gaussian); numpy's ziggurat has no such bound.

    Parameters
    ----------
    out : ndarray of float32 (the fast path) or float64, C-contiguous, writeable
    std : float
        Standard deviation (>= 0).
    rng : Generator
    backend : {"torch", "numpy"} or None
        None: :func:`noise_backend`.
    """
    if out.dtype not in (np.float32, np.float64) or not out.flags.c_contiguous or not out.flags.writeable:
        raise InvalidTypeError(
            f"gaussian_fill needs a writeable C-contiguous float32/float64 array, got {out.dtype} "
            f"(c_contiguous={out.flags.c_contiguous}, writeable={out.flags.writeable})"
        )
    if not std >= 0:
        raise InvalidValueError(f"std must be >= 0, got {std}")
    name = noise_backend(backend)
    seed = int(rng.integers(0, 2**63 - 1))
    if not out.size:
        return out
    if name == "torch":
        from .extras import require

        torch = require("torch", "the torch noise backend")  # lazily: ``import uwbml`` stays light

        gen = torch.Generator().manual_seed(seed)
        torch.from_numpy(out).normal_(0.0, float(std), generator=gen)
    else:
        np.random.Generator(np.random.PCG64(seed)).standard_normal(out=out.reshape(-1), dtype=out.dtype)
        if std != 1.0:
            out *= out.dtype.type(std)
    return out
