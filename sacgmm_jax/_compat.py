"""Small shims so the same code runs on the CPU pin (jax 0.6) and current jax (GPU image)."""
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
