"""Runs one (or every) study of the paper's Section IV; see kctss_jax/studies.

  python experiments/reproduce.py NAME [--out results] [--quick]
  python experiments/reproduce.py all  [--out results] [--quick]

NAME is one of table1, table2, waf, scaling, resilience, maps. Outputs go to
OUT/NAME/: NAME.md (table), NAME.csv, NAME.png (figure) and summary.json.
"""
from __future__ import annotations

import argparse
import json
import time

from kctss_jax import studies


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("name", choices=studies.NAMES + ("all",))
  parser.add_argument("--out", default="results")
  parser.add_argument("--quick", action="store_true", help="tiny sizes (seconds)")
  args = parser.parse_args()
  for name in studies.NAMES if args.name == "all" else (args.name,):
    t0 = time.perf_counter()
    summary = studies.run(name, args.out, quick=args.quick)
    print(f"{name}: {time.perf_counter() - t0:.1f} s")
    print(json.dumps(summary["files"], indent=1), flush=True)


if __name__ == "__main__":
  main()
