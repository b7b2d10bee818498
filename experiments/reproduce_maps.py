"""The maps study (see kctss_jax/studies/maps.py): writes results/maps/.

  python experiments/reproduce_maps.py [--out results] [--quick]
"""
import sys

from reproduce import main

if __name__ == "__main__":
  sys.argv[1:1] = ["maps"]
  main()
