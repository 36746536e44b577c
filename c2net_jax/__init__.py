"""c2net-jax: causal correction of RL policies (C2-Net) in JAX, with MJX environments.

Importing the package does one thing besides defining it: it imports `envs`, which puts XLA:CPU's
LAPACK deadlock guard into `XLA_FLAGS` (see `envs/_xla_cpu.py`; XLA reads its flags once, when JAX
creates its first backend, and importing `envs` or `c2net_jax` creates none). Any program that
builds an env imports `envs` first, so the guard is in place before JAX starts there too.

Brax's own trainers (`brax.training.agents.ppo.train`, ...) need `c2net_jax.compat.install()` on
JAX >= 0.10; the package's training loop does not use the functions it supplies.
"""

import envs  # noqa: F401  (the XLA:CPU guard, before any JAX backend exists)

__version__ = "0.1.0"
