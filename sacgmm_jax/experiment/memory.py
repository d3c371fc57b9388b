"""How many runs of a sweep cell fit in device memory at once.

A run's memory is its whole TrainState (replay buffer, batched env states, agent and optimiser
state; exact, from `jax.eval_shape`) plus the temporaries of a gradient step, which scale with
the batch: estimated as `TEMP_BATCHES` batches of transitions in float32. The budget is
`BUDGET_FRACTION` of the free memory of every device (`memory_stats()`, GPUs), or of
`--memory-limit` per device, or of the host's available RAM (CPU).
"""
from __future__ import annotations

import math
import os
import re

import jax
import numpy as np

from sacgmm_jax.rl import replay
from sacgmm_jax.refine import trainer
from sacgmm_jax.refine.settings import RunSettings

TEMP_BATCHES = 8          # update temporaries ~ this many float32 transition batches (activations, grads)
BUDGET_FRACTION = 0.8     # leave room for XLA's own workspace and fragmentation

_UNITS = {"": 1, "b": 1, "k": 2**10, "kb": 2**10, "kib": 2**10, "m": 2**20, "mb": 2**20, "mib": 2**20,
          "g": 2**30, "gb": 2**30, "gib": 2**30, "t": 2**40, "tb": 2**40, "tib": 2**40}


def parse_bytes(text: str) -> int:
    """'8GiB', '512MB', '1e9' -> bytes."""
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([A-Za-z]*)\s*", str(text))
    if not m or m.group(2).lower() not in _UNITS:
        raise ValueError(f"cannot read a memory size from {text!r}; use e.g. 8GiB, 512MB or 1e9")
    return int(float(m.group(1)) * _UNITS[m.group(2).lower()])


def _nbytes(tree) -> int:
    def itemsize(dtype):  # a threefry key is two uint32
        return 8 if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key) else np.dtype(dtype).itemsize
    return sum(math.prod(x.shape) * itemsize(x.dtype) for x in jax.tree.leaves(tree))


def run_bytes(program: trainer.Program) -> dict[str, int]:
    """{'buffer', 'state' (all of TrainState, buffer included), 'temp', 'total'} bytes of one run."""
    cfg = program.cfg
    ts = jax.eval_shape(program.init, jax.random.key(0), RunSettings.from_config(cfg))
    item = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), ts.buffer.data)
    buffer = replay.memory_bytes(cfg.buffer_rows, item)
    state = _nbytes(ts)
    row_f32 = sum(math.prod(x.shape) * 4 for x in jax.tree.leaves(item))
    temp = TEMP_BATCHES * cfg.sac.batch_size * row_f32 if program.spec.learns else 0
    return {"buffer": buffer, "state": state, "temp": temp, "total": state + temp}


def device_budget(memory_limit: str | None = None) -> tuple[int, str]:
    """(usable bytes per device, where the number comes from)."""
    if memory_limit is not None:
        return int(BUDGET_FRACTION * parse_bytes(memory_limit)), f"--memory-limit {memory_limit}"
    device = jax.local_devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "bytes_limit" in stats:
        free = stats["bytes_limit"] - stats.get("bytes_in_use", 0)
        return int(BUDGET_FRACTION * free), f"{device.device_kind} memory_stats"
    avail = _host_available()
    return int(BUDGET_FRACTION * avail / jax.local_device_count()), "host RAM (MemAvailable)"


def _host_available() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def group_size(n_runs: int, per_run: int, per_device: int, n_devices: int) -> int:
    """Runs per vmapped group: all of them (padded to a multiple of n_devices) if they fit,
    else the most that fit, a multiple of n_devices. ValueError if one run per device does not."""
    fit = per_device // max(per_run, 1)
    if fit < 1:
        raise ValueError(f"one run needs {fmt(per_run)} but a device has {fmt(per_device)} usable; "
                         "lower num_envs, buffer_capacity, image_size or sac.batch_size")
    padded = math.ceil(n_runs / n_devices) * n_devices
    return min(padded, fit * n_devices)


def fmt(n: int) -> str:
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} B"
