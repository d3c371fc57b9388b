"""Several processes (one per host) as one JAX runtime, for `train.py` and `sweep.py`.

Every process runs the same host loop on the same values; arrays laid out over the global
device mesh are built with `to_global`, read back with `fetch`, and only process 0 writes
files (checkpoints go through orbax, which coordinates the processes itself). The output and
cache directories must be on a filesystem all hosts share.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import threading
from pathlib import Path

import jax
import numpy as np
from jax.experimental import multihost_utils


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> None:
    """`jax.distributed.initialize`: all three None lets JAX find them (SLURM, Open MPI, TPU, ...);
    otherwise give all three (`coordinator` as host:port of process 0)."""
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if any(given) and not all(given):
        raise ValueError("give --coordinator, --num-processes and --process-id together (or none of them), got "
                         f"coordinator={coordinator!r}, num_processes={num_processes!r}, process_id={process_id!r}")
    if num_processes is not None and not 0 <= process_id < num_processes:
        raise ValueError(f"--process-id must be in [0, {num_processes}), got {process_id}")
    jax.distributed.initialize(coordinator, num_processes, process_id)


def add_flags(parser: argparse.ArgumentParser) -> None:
    """The command-line flags of `initialize` (train.py, sweep.py)."""
    g = parser.add_argument_group("several hosts (one process per host)")
    g.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first; JAX finds the cluster (SLURM, Open MPI, ...) "
                        "unless the three flags below say it")
    g.add_argument("--coordinator", help="host:port of process 0 (implies --distributed)")
    g.add_argument("--num-processes", dest="num_processes", type=int, help="processes in all")
    g.add_argument("--process-id", dest="process_id", type=int, help="this process's index")


def initialize_from_flags(args: argparse.Namespace) -> None:
    """`initialize` if the flags of `add_flags` ask for it; before any JAX computation."""
    manual = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed or any(v is not None for v in manual):
        initialize(*manual)


def is_main() -> bool:
    """Whether this process writes the outputs."""
    return jax.process_index() == 0


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb"):
    """A file to write `path` through: written whole under a temporary name, then renamed, so
    processes sharing a cache or an output directory never read a partial file. The temporary
    name is the writer's process and thread, so threads writing one path at once do not collide."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, mode) as f:
            yield f
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def to_global(tree, shardings):
    """`tree` (the same values on every process) as arrays laid out by `shardings` (a matching
    tree of shardings, possibly spanning other processes' devices), where `jax.device_put`
    accepts only addressable devices."""
    def put(x, sharding):
        if is_key(x):
            return jax.random.wrap_key_data(put(jax.random.key_data(x), sharding), impl=jax.random.key_impl(x))
        h = np.asarray(jax.device_get(x))
        return jax.make_array_from_callback(h.shape, sharding, lambda i: h[i])

    return jax.tree.map(put, tree, shardings)


def fetch(tree):
    """Host numpy copy of `tree` (no PRNG keys), gathering the parts that live on other processes' devices."""
    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))

    return jax.tree.map(get, tree)


def local(tree):
    """A replicated tree as single-device arrays on this process, to run process-local code on."""
    return jax.tree.map(lambda x: x.addressable_data(0) if isinstance(x, jax.Array) else x, tree)
