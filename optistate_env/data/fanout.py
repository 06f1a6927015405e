"""One fan-out for the commands that run many independent items: ``engine=local|ray``.

:func:`fan_out` runs ``fn(item)`` for every item and yields ``(item, result)`` as each
completes, ``result`` being what ``fn`` returned or the exception it raised (the caller records
the failure; the other items go on). The engines:

- ``engine="local"``, ``workers`` ≤ 1: one item after another in this process;
- ``engine="local"``, ``workers`` > 1: a ``concurrent.futures.ProcessPoolExecutor`` of that
  many spawned processes (a process that dies fails its items: no retries);
- ``engine="ray"``: one Ray task per item (one CPU each), at most ``workers`` in flight, on the
  cluster at ``address`` (None: ``RAY_ADDRESS``; neither: a local Ray with ``workers`` CPUs,
  shut down after), joined by :func:`optistate_env.data.ray_engine.connect`. Before any item
  runs, :func:`~optistate_env.data.ray_engine.preflight` checks every node's package versions
  against this process's and, with ``out``, that it can write ``out``. A task whose worker
  process dies (killed, out of memory, its node lost) is run again by Ray
  (``max_retries`` = :data:`~optistate_env.data.ray_engine.MAX_RETRIES`; an exception raised by
  ``fn`` is not retried): an item's result is yielded once. An item still lost after its
  retries is yielded with Ray's error as its result.

Items are yielded in the order they complete; callers that write tables put them back in their
own order. ``fn`` and the items must pickle (module-level functions, dataclasses, dicts) for
``workers`` > 1 and for Ray.

>>> from optistate_env.data.fanout import fan_out
>>> dict(fan_out(abs, [-1, 2], progress=False))
{-1: 1, 2: 2}

Close the generator (``contextlib.closing``) where the loop may stop early: Ray's tasks in
flight are cancelled, the local pool's queued items dropped.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

from tqdm import tqdm

__all__ = ["ENGINES", "check_engine", "fan_out", "ray_engine", "ray_session"]

log = logging.getLogger(__name__)

ENGINES = ("local", "ray")
T = TypeVar("T")


def check_engine(engine: str) -> str:
    """``engine`` if it is one of :data:`ENGINES`.

    Raises:
        ValueError: another value (the message lists the engines).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine: expected one of {list(ENGINES)}, got {engine!r}")
    return engine


def ray_engine() -> ModuleType:
    """:mod:`optistate_env.data.ray_engine` (Ray is an extra, imported only here).

    Raises:
        ValueError: Ray is not installed (the message says how to install it).
    """
    try:
        from optistate_env.data import ray_engine as module
    except ImportError as e:
        raise ValueError(
            f"engine=ray needs Ray ({e}): pip install -c optistate_env/constraints.txt "
            '"optistate-env[ray]"'
        ) from None
    return module


@contextmanager
def ray_session(address: str | None, workers: int) -> Iterator[Any]:
    """The Ray cluster at ``address`` for the ``with`` block (a local Ray with ``workers`` CPUs
    where there is none; a Ray this process joined already is used as it is), through
    :func:`~optistate_env.data.ray_engine.connect`: an unreachable address is refused within
    :data:`~optistate_env.data.ray_engine.CONNECT_TIMEOUT_S`, naming it. A Ray the block
    started is shut down after it; commands that fan out several times (``reproduce``,
    ``dagger``) hold one session for all of them."""
    session = ray_engine().connect(address, max(1, int(workers)))
    try:
        yield session
    finally:
        session.close()


def fan_out(
    fn: Callable[[T], Any],
    items: Iterable[T],
    *,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    out: str | Path | None = None,
    desc: str = "",
    unit: str = "item",
    progress: bool = True,
    worker_versions: Any = None,
) -> Iterator[tuple[T, Any]]:
    """Run ``fn(item)`` for each of ``items``; yields ``(item, result or exception)`` as each
    completes (see the module docstring). ``out``: the folder the items write into (Ray: every
    node must be able to write it, checked before any item runs); ``desc``, ``unit``: the
    progress bar's; ``worker_versions``: a test's seam, ``callable(versions) -> versions`` in
    each node's version probe.

    Raises:
        ValueError: an unknown engine; Ray not installed, an unreachable ``address``, a node
            with other package versions or one that cannot write ``out`` (before any item
            runs, naming it).
    """
    check_engine(engine)
    todo = list(items)
    workers = max(1, int(workers))
    bar = tqdm(total=len(todo), unit=unit, desc=desc or None, disable=not progress)
    try:
        if engine == "ray":
            yield from _on_ray(fn, todo, workers, address, out, desc, bar, worker_versions)
        elif workers <= 1 or len(todo) <= 1:
            yield from _inline(fn, todo, bar)
        else:
            yield from _in_processes(fn, todo, workers, bar)
    finally:
        bar.close()


def _inline(fn: Callable[[T], Any], todo: list[T], bar: Any) -> Iterator[tuple[T, Any]]:
    for item in todo:
        try:
            result = fn(item)
        except Exception as exc:  # the item's failure: the caller records it
            result = exc
        bar.update(1)
        yield item, result


def _in_processes(
    fn: Callable[[T], Any], todo: list[T], workers: int, bar: Any
) -> Iterator[tuple[T, Any]]:
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        pending: dict[Future, T] = {pool.submit(fn, item): item for item in todo}
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    item = pending.pop(fut)
                    exc = fut.exception()  # a process that died: BrokenProcessPool
                    bar.update(1)
                    yield item, (exc if exc is not None else fut.result())
        finally:
            for fut in pending:
                fut.cancel()


def _call(fn: Callable[[Any], Any], item: Any) -> Any:
    """What a Ray task runs."""
    return fn(item)


def _on_ray(
    fn: Callable[[T], Any],
    todo: list[T],
    workers: int,
    address: str | None,
    out: str | Path | None,
    desc: str,
    bar: Any,
    worker_versions: Any,
) -> Iterator[tuple[T, Any]]:
    engine = ray_engine()
    import ray

    with ray_session(address, workers) as session:
        where = None if out is None else Path(str(out))
        nodes = engine.preflight(where, worker_versions, what="the output folder")
        log.info("%s engine=ray: %s, %d node(s), %d items", desc or "fan-out", session, nodes,
                 len(todo))  # fmt: skip
        task = ray.remote(num_cpus=1, max_retries=engine.MAX_RETRIES, retry_exceptions=False)(_call)
        fn_ref = ray.put(fn)
        queue = deque(todo)
        running: dict[Any, T] = {}

        def submit() -> None:
            while queue and len(running) < workers:
                item = queue.popleft()
                running[task.remote(fn_ref, item)] = item

        try:
            submit()
            while running:
                ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
                finished = [(ref, running.pop(ref)) for ref in ready]
                submit()  # the next items run while the caller handles these
                for ref, item in finished:
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:  # raised by fn: its own error
                        cause = getattr(e, "cause", None)
                        result = cause if isinstance(cause, Exception) else e
                    except ray.exceptions.RayError as e:  # lost after its retries
                        result = e
                    bar.update(1)
                    yield item, result
        finally:
            for ref in running:
                ray.cancel(ref, force=True)
