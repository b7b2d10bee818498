"""`python -m kctss_jax` runs the `kctss` command."""
import sys

from kctss_jax.cli import main

sys.exit(main())
