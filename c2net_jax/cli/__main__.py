"""`python -m c2net_jax.cli ...` is `c2net ...` (for checkouts used without installing)."""

import sys

from c2net_jax.cli import main

if __name__ == "__main__":
  sys.exit(main())
