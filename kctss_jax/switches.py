"""On/off switches read from the environment (``KCTSS_CACHE``, ``KCTSS_PROGRAMS``, ...)."""
import os

# Values that switch a setting off (case and surrounding spaces ignored).
OFF = ("0", "off", "false", "no")


def switched_on(name: str) -> bool:
  """False when environment variable ``name`` holds one of `OFF`; True unset."""
  return os.environ.get(name, "1").strip().lower() not in OFF
