"""c2net-jax: causal correction of RL policies (C2-Net) in JAX, with MJX environments."""

# Importing `envs` first also sets XLA:CPU's flags before any JAX backend exists (envs._xla_cpu).
from envs._quiet import import_mjx_quietly as _import_mjx_quietly

_import_mjx_quietly()

from c2net_jax import compat as _compat  # noqa: E402

_compat.install()

__version__ = "0.1.0"
