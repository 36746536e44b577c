"""The JAX compatibility shim that lets Brax 0.14.2 train on JAX >= 0.10."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding

from c2net_jax import compat


def test_replicated_adds_device_axis():
  tree = {"a": jnp.arange(3.0), "b": (np.ones((2, 2)), jnp.zeros(()))}
  devices = jax.local_devices()
  out = compat.device_put_replicated(tree, devices)
  assert out["a"].shape == (len(devices), 3)
  assert out["b"][0].shape == (len(devices), 2, 2) and out["b"][1].shape == (len(devices),)
  assert isinstance(out["a"].sharding, NamedSharding)
  np.testing.assert_array_equal(np.asarray(out["a"][0]), np.arange(3.0))


def test_sharded_stacks_shards():
  devices = jax.local_devices()
  shards = [{"x": jnp.full((2,), float(i))} for i in range(len(devices))]
  out = compat.device_put_sharded(shards, devices)
  assert out["x"].shape == (len(devices), 2)
  np.testing.assert_array_equal(np.asarray(out["x"][0]), [0.0, 0.0])


def test_install_only_fills_missing_and_is_idempotent():
  compat.install()
  assert hasattr(jax, "device_put_replicated") and hasattr(jax, "device_put_sharded")
  assert compat.install() == []
