"""kctss_jax: KC-TSS multi-robot search planning as batched JAX kernels."""
import importlib

from kctss_jax import xla_flags as _xla_flags

_xla_flags.enable_default()  # before anything starts JAX's backend

from kctss_jax import cache as _cache  # noqa: E402
from kctss_jax.scenario import random_scenario, stack, unstack  # noqa: E402
from kctss_jax.types import Plan, PlannerConfig, Scenario, TSPConfig  # noqa: E402

CACHE_DIR = _cache.enable_default()  # the persistent XLA cache folder, or None

# The planner pulls in every kernel; load it on first use so that importing one
# kernel module stays light.
_LAZY = {"plan": "kctss_jax.planner", "plan_batch": "kctss_jax.planner",
         "trim": "kctss_jax.planner", "simulate": "kctss_jax.mission",
         "simulate_batch": "kctss_jax.mission", "gmm_prior": "kctss_jax.belief",
         "MissionConfig": "kctss_jax.types", "MissionResult": "kctss_jax.types",
         "MissionStats": "kctss_jax.mission"}


def __getattr__(name):
  if name in _LAZY:
    return getattr(importlib.import_module(_LAZY[name]), name)
  raise AttributeError(f"module 'kctss_jax' has no attribute {name!r}")


__all__ = ["MissionConfig", "MissionResult", "MissionStats", "Plan", "PlannerConfig",
           "Scenario", "TSPConfig", "gmm_prior", "plan", "plan_batch",
           "random_scenario", "simulate", "simulate_batch", "stack", "trim",
           "unstack"]
__version__ = "0.2.0"
