"""Small shims so the same code gives the same numbers on the CPU pin (jax 0.6) and on current
jax on a GPU."""
import functools

import jax

try:  # jax >= 0.8
    enable_x64 = jax.enable_x64
except AttributeError:  # jax 0.6 / 0.7
    from jax.experimental import enable_x64 as _enable_x64

    def enable_x64(new_val: bool = True):
        """Context manager turning 64-bit types on (or off) inside its block."""
        if new_val:
            return _enable_x64()
        from jax.experimental import disable_x64

        return disable_x64()


def full_float32(fn):
    """Trace `fn` with every float32 matmul in full precision, not TF32 (the GPU default).

    TF32 keeps 10 mantissa bits: the skill's small contractions then differ from the CPU's by
    1e-4 relative, enough to fail SEDS's stability bound and move GMR off its reference; at
    these sizes it saves nothing. Enters a fresh context per call, so calls may nest.
    """
    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return wrapped
