"""The resilience study (see kctss_jax/studies/resilience.py): writes results/resilience/.

  python experiments/reproduce_resilience.py [--out results] [--quick]
"""
import sys

from reproduce import main

if __name__ == "__main__":
  sys.argv[1:1] = ["resilience"]
  main()
