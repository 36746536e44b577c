"""Which env an artifact belongs to, and the check that artifacts combined belong to the same one.

Every artifact (transitions, causal graph, NCM, weight head, linear SCM) records in its meta the
env it was made on: `env`, the registry name, and `spec_fingerprint`, `EnvSpec.fingerprint()` of
the env its data came from (`record`). The transitions know it from their spec; a graph from the
transitions it was discovered on, an NCM from the transitions it was fitted on, a weight head and
a linear SCM from their NCM and data. A sweep.json records the env its rollouts ran on.

`check` is what every loader that combines artifacts calls: two fingerprints that differ are a
ValueError of one line that names the file that does not fit and the env each side belongs to.
A file written before artifacts recorded their env has no fingerprint; `check` accepts it, and
the caller's comparison of variable names (the only check such files had) is what applies.
"""

from __future__ import annotations

from typing import Any, Mapping

from envs.spec import EnvSpec

ENV, FINGERPRINT = "env", "spec_fingerprint"  # the reserved top-level keys of an artifact's meta


def of_spec(spec: EnvSpec) -> dict[str, str]:
  """{"env", "spec_fingerprint"} of an env spec."""
  return {ENV: spec.name, FINGERPRINT: spec.fingerprint()}


def record(meta: Mapping[str, Any] | None) -> dict[str, str]:
  """The identity keys that `meta` holds ({} for a file that predates them): the name alone does
  not identify an env, so a name without a fingerprint is left out."""
  meta = meta if isinstance(meta, Mapping) else {}
  fingerprint = meta.get(FINGERPRINT)
  if not isinstance(fingerprint, str) or not fingerprint:
    return {}
  env = meta.get(ENV)
  return (
    {ENV: env, FINGERPRINT: fingerprint} if isinstance(env, str) else {FINGERPRINT: fingerprint}
  )


def check(
  what: str, found: Mapping[str, Any] | None, against: str, expected: Mapping[str, Any] | None
) -> None:
  """A one-line ValueError unless `found` (the identity of the file named by `what`) and `expected`
  (that of what it is combined with, described by `against`) are the same env; passes when either
  records no fingerprint (a file written before artifacts recorded it)."""
  a, b = record(found), record(expected)
  if not a or not b or a[FINGERPRINT] == b[FINGERPRINT]:
    return
  env_a, env_b = a.get(ENV, "an unnamed env"), b.get(ENV, "an unnamed env")
  if env_a != env_b:
    raise ValueError(
      f"{what} belongs to {env_a} (spec {a[FINGERPRINT]}), not to {env_b} (spec {b[FINGERPRINT]}), "
      f"the env of {against}"
    )
  raise ValueError(
    f"{what} belongs to another build of {env_a} (spec {a[FINGERPRINT]}) than {against} "
    f"(spec {b[FINGERPRINT]}): their options, sizes, names, dt or episode length differ"
  )
