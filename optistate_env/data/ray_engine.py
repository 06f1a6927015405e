"""Collection on Ray (``optistate collect engine=ray``): one Ray task per trajectory.

Each task runs the same per-trajectory collection as ``engine=local`` (a TorchRL ``Collector``
over the seeded env, :func:`optistate_env.data.collect._collect_terrain` with one seed), so a
trajectory depends on its seed and the settings only and is bit for bit the one
``engine=local`` writes. A task stages its finished trajectory as one file in
``<out>/.staging_<shard>/`` (written to a temporary name, then renamed: a half-written file never
carries the final name); the driver is the shard's one writer: it moves each staged trajectory
into the shard, in the order of ``engine=local`` with one worker (terrain by terrain, seed by
seed) whichever task finished first, and rewrites the index (``meta.json``) after it, so the
dataset never shows a half-written trajectory. The dataset has the schema and shard layout of
``engine=local`` (one shard per run).

**Faults.** A worker process that dies (killed, out of memory, its node lost) fails its task as
a system failure; Ray runs the task again on another worker (``max_retries``), and the retry
stages the same file again. The driver writes a trajectory once, when its task returns, so
nothing is duplicated or lost. A task that still fails after its retries stops the collection
with an error naming the trajectory (what was written stays readable; ``resume=true`` collects
the rest).

**Before any work**: the cluster at ``address`` (default ``RAY_ADDRESS``; none: a local Ray
with ``workers`` CPUs) must answer within :data:`CONNECT_TIMEOUT_S`; every node's worker must
run the driver's versions of the package and its runtime dependencies
(:data:`COMPARED_PACKAGES`) and must be able to write ``out``. Each refusal is a ``ValueError``
naming what was expected and what came, raised before anything is written.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any

import ray
import torch
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
from tensordict import TensorDict

from optistate_env.data import collect as _collect
from optistate_env.versions import running_versions

__all__ = [
    "COMPARED_PACKAGES",
    "CONNECT_TIMEOUT_S",
    "MAX_RETRIES",
    "RaySession",
    "collect_on_ray",
    "connect",
    "preflight",
]

log = logging.getLogger(__name__)

# seconds the cluster's address must answer in (a TCP connect to its GCS port)
CONNECT_TIMEOUT_S = 10.0
# retries of a trajectory whose worker died (Ray's task retries on system failures)
MAX_RETRIES = 3
# what a worker must run at the driver's version (besides Python)
COMPARED_PACKAGES = ("optistate-env", "ray", "torch", "torchrl", "tensordict", "mujoco",
                     "numpy", "numba", "gymnasium", "pin", "casadi", "osqp")  # fmt: skip


class RaySession:
    """The Ray a command runs on; :meth:`close` shuts down only a Ray it started."""

    def __init__(self, address: str | None, started: bool) -> None:
        self.address, self.started = address, started

    def close(self) -> None:
        if self.started and ray.is_initialized():
            ray.shutdown()

    @property
    def gcs_address(self) -> str:
        """The address of the cluster joined (``host:port`` of its GCS)."""
        return str(ray.get_runtime_context().gcs_address)

    def cpus(self) -> int:
        """The cluster's CPUs (all nodes), at least 1."""
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def __str__(self) -> str:
        if self.address is None:
            return "a local Ray" if self.started else "the running Ray session"
        return f"the Ray cluster at {self.address}"


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of a ``host:port`` or ``ray://host:port`` address; None for ``auto`` and
    ``local`` (Ray finds those itself)."""
    text = address.split("://", 1)[1] if "://" in address else address
    if text in ("auto", "local"):
        return None
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"address: expected host:port (or ray://host:port, auto), got {address!r}")
    return host.strip("[]"), int(port)


def connect(address: str | None, workers: int) -> RaySession:
    """Join the Ray cluster at ``address`` (None: ``RAY_ADDRESS``; neither: start a local Ray
    with ``workers`` CPUs). A Ray already initialised in this process (a test's session, a
    user's own ``ray.init``) is used as it is, where no address is given or it is that one.

    Raises:
        ValueError: the address does not answer within :data:`CONNECT_TIMEOUT_S`, is not a
            Ray cluster, or is not the one this process joined already (the message names it;
            nothing is written).
    """
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is not None:
        _check_reachable(str(address))
    if ray.is_initialized():
        joined = ray.get_runtime_context().gcs_address
        hp = None if address is None else _host_port(str(address))
        if hp is not None and f"{hp[0]}:{hp[1]}" != joined:
            raise ValueError(
                f"engine=ray: this process has joined the Ray cluster at {joined} already; "
                f"address {address!r} is another: ray.shutdown() first; nothing written"
            )
        return RaySession(None, started=False)
    if address is None:
        ray.init(num_cpus=int(workers), include_dashboard=False, log_to_driver=False)
        return RaySession(None, started=True)
    try:
        ray.init(address=str(address), log_to_driver=False)
    except Exception as e:  # Ray raises ConnectionError, RuntimeError, ... by cause
        raise ValueError(
            f"engine=ray: could not join a Ray cluster at address {address!r} ({e}); "
            "nothing written"
        ) from None
    return RaySession(str(address), started=False)


# HTTP/2's client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS is one)
# answers with its own SETTINGS frame (type 4) before anything else.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _check_reachable(address: str) -> None:
    """Refuses (``ValueError`` naming it) an address whose port does not accept a TCP
    connection, or does not answer as a gRPC server (Ray's GCS), within
    :data:`CONNECT_TIMEOUT_S` (``ray.init`` would wait for minutes on a port that answers but
    is not Ray's). A TLS cluster (``RAY_USE_TLS=1``) is checked for the TCP connection only."""
    hp = _host_port(address)
    if hp is None:
        return
    hint = ("nothing written. Start one with `ray start --head` and pass the address it "
            "prints, or leave address unset (and RAY_ADDRESS empty) for a local Ray")  # fmt: skip
    try:
        conn = socket.create_connection(hp, timeout=CONNECT_TIMEOUT_S)
    except OSError as e:
        raise ValueError(
            f"engine=ray: cannot reach the Ray cluster at address {address!r} ({e}); {hint}"
        ) from None
    with conn:
        if os.environ.get("RAY_USE_TLS", "0") not in ("", "0"):
            return
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        try:
            conn.sendall(_H2_PREFACE)
            head = b""
            while len(head) < 9:
                conn.settimeout(max(deadline - time.monotonic(), 1e-3))
                chunk = conn.recv(9 - len(head))
                if not chunk:
                    break
                head += chunk
        except OSError as e:
            head = f"{type(e).__name__}: {e}".encode()
        if len(head) != 9 or head[3] != 4:
            raise ValueError(
                f"engine=ray: the address {address!r} answers but not as a Ray cluster's GCS "
                f"(no gRPC reply within {CONNECT_TIMEOUT_S:g} s: {head[:60]!r}); {hint}"
            )


def _local_versions() -> dict[str, str | None]:
    versions = running_versions(list(COMPARED_PACKAGES))
    versions.pop("platform", None)
    return versions


def _probe_dir(out: Path) -> str | None:
    """None if this process can create ``out`` (if missing) and write a file in it, else why
    not. A folder it created for the probe is removed again."""
    created = []
    try:
        missing = [p for p in [out, *out.parents] if not p.exists()]
        for p in reversed(missing):
            p.mkdir()
            created.append(p)
        probe = out / f".probe_{uuid.uuid4().hex}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        return f"{type(e).__name__}: {e}"
    finally:
        for p in reversed(created):
            try:
                p.rmdir()
            except OSError:
                pass
    return None


@ray.remote(num_cpus=0)
def _probe(out: str | None, alter_versions: Any) -> dict[str, Any]:
    versions = _local_versions()
    if alter_versions is not None:  # a test's seam: what a worker with other packages reports
        versions = alter_versions(versions)
    write = None if out is None else _probe_dir(Path(out))
    return {"versions": versions, "write": write, "host": socket.gethostname()}


def preflight(
    out: Path | None, alter_versions: Any = None, what: str = "the dataset folder"
) -> int:
    """Check every alive node before any work: its worker's package versions against the
    driver's, then that it can write ``out`` (None: the versions only, for work whose
    workers write nothing; ``what``: the folder's name in the refusal). Returns the number of
    nodes.

    Raises:
        ValueError: a node runs other versions (both named), or cannot write ``out``.
    """
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    where = None if out is None else str(Path(out).absolute())
    refs = [
        _probe.options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)
        ).remote(where, alter_versions)
        for n in nodes
    ]
    reports = ray.get(refs)
    here = _local_versions()
    for node, rep in zip(nodes, reports, strict=True):
        there = rep["versions"]
        diff = [k for k in sorted(set(here) | set(there)) if here.get(k) != there.get(k)]
        if diff:
            both = "; ".join(f"{k} {here.get(k)} on the driver, {there.get(k)} there"
                             for k in diff)  # fmt: skip
            raise ValueError(
                f"engine=ray: the worker on node {rep['host']} ({node['NodeManagerAddress']}) "
                f"runs other package versions than the driver: {both}. Install the same "
                "versions on every node (pip install -c optistate_env/constraints.txt ...); "
                "nothing written"
            )
    for node, rep in zip(nodes, reports, strict=True):
        if rep["write"] is not None:
            raise ValueError(
                f"engine=ray: the worker on node {rep['host']} ({node['NodeManagerAddress']}) "
                f"cannot write {what} {out} ({rep['write']}): it must be a folder "
                "every node can write (a shared file system); nothing written"
            )
    return len(nodes)


class _Stager:
    """The writer a Ray task hands its trajectory to: one file, renamed into place."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def add_trajectory(self, ticks: TensorDict, frames: TensorDict | None, **_: Any) -> int:
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp")
        torch.save(
            {"ticks": ticks.to_dict(), "frames": None if frames is None else frames.to_dict()},
            tmp,
        )
        os.replace(tmp, self.path)
        return 0


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass


@ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)
def _trajectory(
    cfg: dict[str, Any], terrain: str, seed: int, policy: Any, settings: dict[str, Any],
    staged: str,
) -> dict[str, Any]:  # fmt: skip
    """One trajectory, as ``engine=local`` collects it, staged at ``staged``."""
    cfg = {**cfg, "_on_trajectory": None, "_timing": None, "progress": False}
    written = {"trajectories": 0, "ticks": 0, "frames": 0, "falls": 0}
    _collect._collect_terrain(cfg, terrain, [seed], policy, 1, _Stager(Path(staged)), settings,
                              _collect._Signals(), written, _NoBar())  # fmt: skip
    return {"pid": os.getpid(), "ticks": written["ticks"]}


def _load(path: Path) -> tuple[TensorDict, TensorDict | None]:
    d = torch.load(path, weights_only=True)
    ticks = TensorDict(d["ticks"], [next(iter(d["ticks"].values())).shape[0]])
    frames = d["frames"]
    if frames is not None:
        frames = TensorDict(frames, [next(iter(frames.values())).shape[0]])
    return ticks, frames


def collect_on_ray(
    cfg: dict[str, Any],
    todo: dict[str, list[int]],
    policy: Any,
    writer: Any,
    settings: dict[str, Any],
    signals: Any,
    written: dict[str, int],
    bar: Any,
) -> list[dict[str, Any]]:
    """Run the trajectories of ``todo`` as Ray tasks, at most ``workers`` at once, and write
    them into ``writer``'s shard in the order of ``todo`` (terrain by terrain, seed by seed:
    the order of ``engine=local`` with one worker), each as soon as it and those before it have
    completed (one that completes early waits, staged, for them), so the dataset does not
    depend on which task finished first. Returns, per trajectory, the pid of the worker that
    finished it (``{"terrain", "seed", "pid"}``).

    Raises:
        RuntimeError: a trajectory failed after :data:`MAX_RETRIES` retries (or with an error
            of its own); the trajectories written before stay in the dataset.
    """
    staging = writer.root / f".staging_{writer.shard['name']}"
    staging.mkdir(exist_ok=True)
    policy_ref = ray.put(policy)
    task_cfg = {k: v for k, v in cfg.items() if k not in ("_on_trajectory", "_timing")}
    order = [(t, s) for t, seeds in todo.items() for s in seeds]
    queue = deque(order)
    running: dict[Any, tuple[str, int, Path]] = {}
    arrived: dict[tuple[str, int], tuple[Path, dict[str, Any]]] = {}  # staged, not yet written
    done: list[dict[str, Any]] = []
    workers = int(cfg["workers"])

    def submit() -> None:
        while queue and len(running) < workers:
            terrain, seed = queue.popleft()
            path = staging / f"{terrain}_{seed}.pt"
            ref = _trajectory.remote(task_cfg, terrain, seed, policy_ref, settings, str(path))
            running[ref] = (terrain, seed, path)

    def write(terrain: str, seed: int, path: Path, result: dict[str, Any]) -> None:
        ticks, frames = _load(path)
        with signals.critical():
            writer.add_trajectory(
                ticks, frames, seed=seed, policy=str(cfg["policy"]), settings=settings
            )
            written["trajectories"] += 1
            written["ticks"] += ticks.shape[0]
            written["frames"] += 0 if frames is None else frames.shape[0]
            written["falls"] += int(ticks["fell"].any())
        path.unlink()
        done.append({"terrain": terrain, "seed": seed, "pid": result["pid"]})
        bar.update(1)
        if cfg["_on_trajectory"] is not None:
            cfg["_on_trajectory"](terrain, seed)

    try:
        submit()
        while running:
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
            finished = [(ref, running.pop(ref)) for ref in ready]
            submit()  # the next trajectories run while this process writes the finished ones
            for ref, (terrain, seed, path) in finished:
                try:
                    arrived[(terrain, seed)] = (path, ray.get(ref))
                except ray.exceptions.RayError as e:
                    raise RuntimeError(
                        f"collect engine=ray: trajectory seed {seed} on {terrain} failed "
                        f"(after up to {MAX_RETRIES} retries of a lost worker): {e}; the "
                        f"{written['trajectories']} trajectories written so far are kept: run "
                        "the same command with resume=true to collect the rest"
                    ) from None
            while len(done) < len(order) and order[len(done)] in arrived:
                terrain, seed = order[len(done)]
                write(terrain, seed, *arrived.pop((terrain, seed)))
    finally:
        for ref in running:
            ray.cancel(ref, force=True)
        shutil.rmtree(staging, ignore_errors=True)
    return done
