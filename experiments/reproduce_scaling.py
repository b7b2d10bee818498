"""The scaling study (see kctss_jax/studies/scaling.py): writes results/scaling/.

  python experiments/reproduce_scaling.py [--out results] [--quick]
"""
import sys

from reproduce import main

if __name__ == "__main__":
  sys.argv[1:1] = ["scaling"]
  main()
