"""Launch one Python snippet as several JAX processes on this machine (fake CPU devices each),
joined by `distributed.initialize`: how the tests run the multi-host code paths without hosts."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def run(code: str, processes: int, devices_per_process: int, timeout: float) -> list[str]:
    """Run `code` in `processes` processes after `distributed.initialize` (not called for one
    process); their stdouts.

    Fails with the stderr of the first process that failed."""
    port = _free_port()
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices_per_process}",
           "JAX_PLATFORMS": "cpu"}
    procs = []
    for pid in range(processes):
        init = f"distributed.initialize('localhost:{port}', {processes}, {pid}); " if processes > 1 else ""
        prelude = (f"import sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); from sacgmm_jax.experiment import distributed; "
                   f"{init}import jax; "
                   f"assert jax.process_count() == {processes} and jax.device_count() == {processes * devices_per_process}; ")
        procs.append(subprocess.Popen([sys.executable, "-c", prelude + code], cwd=ROOT, env=env, text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    outs = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=timeout)
            assert p.returncode == 0, f"process {len(outs)} failed:\n{err[-3000:]}"
            outs.append(out)
    finally:
        for p in procs:
            p.kill()
    return outs
