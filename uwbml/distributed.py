"""Independent units of work, run in this process or spread over a ``dask.distributed`` cluster.

A campaign's shards (:func:`uwbml.sim.simulator.run_simulation`) and the fits of the
cross-platform and P4 grids are *units*: each is a pure function of its own description
(and of read-only data shared by all), seeded from its own key, never from the order in
which units run.  :func:`map_units` runs them and returns their results in plan order, so
the caller aggregates exactly as a serial loop would and the output is byte-identical
whichever scheduler ran it.

``scheduler`` is

* ``None``: a plain loop in this process (the default; no dask needed);
* ``"local"`` or ``"local:N"``: a :class:`distributed.LocalCluster` of one single-threaded
  worker process per CPU (or ``N``), started for the run and closed after it;
* an address (``"tcp://host:8786"``): a running scheduler, whose workers must run the
  same uwbml (code and the packages that change numbers: checked, see below);
* a :class:`distributed.Client`: used as it is, not closed.

A worker that dies while it runs a unit (killed, out of memory, its machine lost) loses
nothing: the scheduler gives the unit to another worker (up to dask's
``distributed.scheduler.allowed-failures``, default 3); any other exception but a uwbml
error (a bad setting, bad data: those are raised at once, a rerun would repeat them) is
retried ``retries`` times.  Every unit checks, on its worker, that the worker runs the same
uwbml source and the same numpy / scipy / pandas / pyarrow / scikit-learn / torch versions
as the client (:func:`environment`): a different version could change the numbers or the
parquet bytes, and is refused with a :class:`~uwbml.errors.ConfigError` naming it.

Needs the ``dask`` extra (``pip install 'uwbml[dask]'``) for every scheduler but ``None``.
docs/scaling.md: how to start a cluster, and the measured speed-up.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import platform
import re
import sys
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence, Sized
from importlib import metadata
from pathlib import Path
from typing import Any

from .errors import ConfigError, InvalidValueError, UwbmlError
from .extras import require

__all__ = ["ClusterError", "Executor", "environment", "executor", "map_units", "worker_threads"]

#: packages whose version can change a unit's numbers (or the parquet bytes it writes)
_NUMERIC_PACKAGES = ("numpy", "scipy", "pandas", "pyarrow", "scikit-learn", "torch")

#: files of the package that decide what a unit computes (code, device profiles, configs)
_SOURCE_SUFFIXES = (".py", ".yaml", ".json")

_WHAT = "a dask scheduler (scheduler= / --scheduler)"


class ClusterError(UwbmlError, RuntimeError):
    """The cluster could not run a unit: no worker came, or a unit killed every worker it ran on."""


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@functools.cache
def environment() -> dict[str, str | None]:
    """What a worker must share with the client for identical output (cached per process).

    ``uwbml_source`` is the SHA-256 of the package's ``.py`` / ``.yaml`` / ``.json`` files
    (relative path and bytes, sorted); the rest are the versions of Python (major.minor),
    uwbml and the numeric packages (None: not installed).
    """
    from . import __version__

    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.suffix in _SOURCE_SUFFIXES and "__pycache__" not in p.parts and p.is_file():
            digest.update(p.relative_to(root).as_posix().encode() + b"\0")
            digest.update(p.read_bytes() + b"\0")
    env: dict[str, str | None] = {"python": ".".join(platform.python_version_tuple()[:2]),
                                  "uwbml": __version__, "uwbml_source": digest.hexdigest()}
    for pkg in _NUMERIC_PACKAGES:
        try:
            env[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            env[pkg] = None
    return env


def _environment_mismatch(expected: dict[str, str | None]) -> str | None:
    ours = environment()
    diff = [f"{k} {ours.get(k)!r} (client {v!r})" for k, v in expected.items() if ours.get(k) != v]
    if not diff:
        return None
    host = platform.node()
    return (f"dask worker on {host} differs from the client: {', '.join(diff)}; the output would not be "
            "the one of a serial run. Install the same uwbml checkout and package versions on every "
            "worker (docs/scaling.md)")


class _Failed:
    """A uwbml error raised by a unit: returned, not raised, so dask does not retry it."""

    def __init__(self, exc: BaseException):
        self.exc = exc


def _call(fn: Callable, shared: Any, unit: Any, expected_env: dict | None) -> Any:
    """Run one unit on a worker (``expected_env``: the client's :func:`environment`)."""
    if expected_env is not None:
        problem = _environment_mismatch(expected_env)
        if problem:
            return _Failed(ConfigError(problem))
    try:
        return fn(unit) if shared is None else fn(shared, unit)
    except UwbmlError as exc:
        return _Failed(exc)


def worker_threads() -> int | None:
    """Threads a unit may use for itself: 1 inside a dask worker (the cluster's processes and
    threads are the parallelism: one per core), None (the caller's default) elsewhere."""
    dist = sys.modules.get("distributed")  # a dask worker has imported it; a plain run need not
    if dist is None:
        return None
    try:
        dist.get_worker()
    except ValueError:
        return None
    return 1


class Executor:
    """Runs lists of units; made by :func:`executor` (serial, or on one dask client)."""

    def __init__(self, client=None, *, retries: int = 2):
        self.client = client
        self.retries = retries
        self._scattered: dict[int, tuple[Any, Any]] = {}  # id -> (object, future): one copy per run

    def _scatter(self, shared: Any):
        """The future of ``shared`` on the cluster, sent to every worker on first use."""
        if shared is None:
            return None
        if id(shared) not in self._scattered:
            self._scattered[id(shared)] = (shared, self.client.scatter(shared, broadcast=True, hash=False))
        return self._scattered[id(shared)][1]

    def release(self) -> None:
        """Drop the shared data sent to the workers (:func:`executor` does it at the end)."""
        if self.client is not None and self._scattered:
            self.client.cancel([f for _, f in self._scattered.values()])
        self._scattered.clear()

    @property
    def distributed(self) -> bool:
        """True when units run on a dask cluster."""
        return self.client is not None

    def map(self, fn: Callable, units: Iterable[Any], *, shared: Any = None, progress: bool | None = False,
            desc: str = "units", unit: str = "unit", weights: Sequence[int] | None = None,
            initial: int = 0, total: int | None = None) -> list:
        """``[fn(u) for u in units]`` (``fn(shared, u)`` when ``shared`` is given), in plan order.

        Parameters
        ----------
        fn : callable
            A module-level function (workers import it by name).
        units : iterable
            Picklable unit descriptions; consumed lazily (a generator of large units is
            never held whole: on a cluster, at most a few units per worker thread are in
            flight).
        shared : object, optional
            Read-only data every unit needs (sent once to each worker, not once per unit).
        progress : bool or None
            A tqdm bar on stderr (None: when stderr is a terminal; ``desc``, ``unit``), advanced by ``weights[i]`` (default 1)
            when unit ``i`` is done, starting at ``initial`` of ``total`` (default
            ``initial + sum(weights)``, or the number of units).

        Returns
        -------
        list
            One result per unit, in the order of ``units``.

        Raises
        ------
        UwbmlError
            The first uwbml error a unit raised (the units in flight are cancelled).
        ClusterError
            A unit was on a worker that died ``allowed-failures`` times.
        """
        from tqdm.auto import tqdm

        if weights is not None:
            weights = [int(w) for w in weights]
        if total is None:
            n = len(weights) if weights is not None else (len(units) if isinstance(units, Sized) else None)
            total = None if n is None else initial + (sum(weights) if weights is not None else n)
        bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=None if progress is None else not progress)

        def step(i: int) -> int:
            if weights is None:
                return 1
            if i >= len(weights):
                raise InvalidValueError(f"{desc}: weights has {len(weights)} entries, but there are more units")
            return weights[i]

        try:
            if self.client is None:
                out = []
                for i, u in enumerate(units):
                    out.append(fn(u) if shared is None else fn(shared, u))
                    bar.update(step(i))
                return out
            return self._map_dask(fn, units, shared, bar, step, desc)
        finally:
            bar.close()

    def _window(self) -> int:
        """Units in flight: two per worker thread (a queue so no thread idles), at least 4."""
        return max(4, 2 * sum(self.client.nthreads().values()))

    def _map_dask(self, fn, units, shared, bar, step, desc) -> list:
        distributed = require("distributed", _WHAT)
        client = self.client
        token = uuid.uuid4().hex[:8]
        tag = re.sub(r"[^A-Za-z0-9_.-]+", "-", desc).strip("-") or "unit"
        shared_f = self._scatter(shared)
        env = environment()
        todo = enumerate(units)
        results: dict[int, Any] = {}
        position: dict[str, int] = {}
        inflight: dict[int, Any] = {}  # the units submitted and not yet back (described on a failure)
        pending = distributed.as_completed(loop=client.loop)

        def submit() -> bool:
            nxt = next(todo, None)
            if nxt is None:
                return False
            i, u = nxt
            fut = client.submit(_call, fn, shared_f, u, env, key=f"uwbml-{tag}-{token}-{i}",
                                retries=self.retries, pure=False)
            position[fut.key] = i
            inflight[i] = u
            pending.add(fut)
            return True

        try:
            for _ in range(self._window()):
                if not submit():
                    break
            for fut in pending:
                i = position.pop(fut.key)
                try:
                    r = fut.result()
                except distributed.KilledWorker as exc:
                    raise ClusterError(
                        f"{desc}: unit {i} ({_describe(inflight[i])}) was on a worker that died, allowed-failures "
                        "times in a row (out of memory? see the workers' logs); rerun to resume"
                    ) from exc
                if isinstance(r, _Failed):
                    raise r.exc
                results[i] = r
                del inflight[i]
                bar.update(step(i))
                while pending.count() < self._window() and submit():
                    pass
        finally:
            left = list(pending.futures)
            pending.clear()
            if left:
                client.cancel(left)
        return [results[i] for i in range(len(results))]


def _describe(unit: Any) -> str:
    """A short description of a unit for an error message (its leading plain fields)."""
    parts = unit if isinstance(unit, tuple) else (unit,)
    shown = [repr(x) if isinstance(x, (str, int, float)) else type(x).__name__ for x in parts[:4]]
    return ", ".join(shown) + (", ..." if len(parts) > 4 else "")


def _parse(scheduler: str) -> tuple[str, int | None]:
    s = scheduler.strip()
    m = re.fullmatch(r"local(?::(\d+))?", s)
    if m:
        n = int(m.group(1)) if m.group(1) else None
        if n is not None and n < 1:
            raise ConfigError(f"scheduler {scheduler!r}: local:N needs N >= 1 workers")
        return "local", n
    if re.fullmatch(r"[a-z0-9+]+://\S+", s) or re.fullmatch(r"[\w.-]+:\d+", s):
        return "address", None
    raise ConfigError(f"scheduler {scheduler!r} is not 'local', 'local:N' or a scheduler address "
                      "such as tcp://host:8786 (dask scheduler prints it; docs/scaling.md)")


@contextlib.contextmanager
def executor(scheduler=None, *, retries: int = 2, connect_timeout_s: float = 60.0) -> Iterator[Executor]:
    """An :class:`Executor` for ``scheduler`` (module docstring), open for the ``with`` block.

    Raises
    ------
    ConfigError
        ``scheduler`` is not ``None``, ``"local"``, ``"local:N"``, an address or a Client.
    MissingExtraError
        A cluster was asked for without the ``dask`` extra.
    ClusterError
        No worker joined the scheduler within ``connect_timeout_s``.
    """
    if retries < 0:
        raise InvalidValueError(f"retries must be >= 0, got {retries}")
    if scheduler is None:
        yield Executor()
        return
    if not isinstance(scheduler, str):
        distributed = require("distributed", _WHAT)
        if not isinstance(scheduler, distributed.Client):
            raise ConfigError(f"scheduler must be None, 'local', an address or a distributed.Client, "
                              f"got {type(scheduler).__name__}")
        ex = Executor(scheduler, retries=retries)
        try:
            yield ex
        finally:
            ex.release()
        return
    kind, n = _parse(scheduler)
    distributed = require("distributed", _WHAT)
    with contextlib.ExitStack() as stack:
        if kind == "local":
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=n or _cpus(), threads_per_worker=1, processes=True, dashboard_address=None))
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(scheduler, timeout=connect_timeout_s))
            except OSError as exc:
                raise ClusterError(f"cannot reach the dask scheduler at {scheduler}: {exc}; start one with "
                                   "`dask scheduler` and pass the address it prints") from None
        try:
            client.wait_for_workers(1, timeout=connect_timeout_s)
        except TimeoutError:
            raise ClusterError(f"no dask worker joined {scheduler} within {connect_timeout_s:.0f} s; start "
                               f"workers with `dask worker {scheduler}`") from None
        ex = Executor(client, retries=retries)
        try:
            yield ex
        finally:
            ex.release()


def map_units(fn: Callable, units: Iterable[Any], *, scheduler=None, shared: Any = None,
              retries: int = 2, **progress) -> list:
    """Run ``fn`` on every unit (``fn(shared, unit)`` with ``shared``) on ``scheduler``; results
    in plan order.  One :func:`executor` for one call; ``progress``: the keywords of
    :meth:`Executor.map` (``progress``, ``desc``, ``unit``, ``weights``, ``initial``, ``total``).

    Examples
    --------
    >>> map_units(abs, [-1, 2, -3])
    [1, 2, 3]
    """
    with executor(scheduler, retries=retries) as ex:
        return ex.map(fn, units, shared=shared, **progress)
