"""tasrp: reproducible TASRP multi-UAV pursuit experiments in JAX (Brax + MuJoCo MJX)."""

import os as _os

# jaxlib 0.10.x on the CPU can hang for ever on vmapped MJX rollouts inside lax.scan
# (SPEC §9); disabling the concurrency-optimised scheduler avoids it. The flag only
# affects the CPU backend, so it is harmless on the GPU. It must be set before jax starts.
_CPU_HANG_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _CPU_HANG_FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _CPU_HANG_FLAG).strip()

__version__ = "0.1.0"
