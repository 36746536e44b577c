"""c2net-jax: causal correction of RL policies (C2-Net) in JAX, with MJX environments."""

from c2net_jax import compat as _compat

_compat.install()

__version__ = "0.1.0"
