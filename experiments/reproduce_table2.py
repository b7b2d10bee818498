"""The table2 study (see kctss_jax/studies/table2.py): writes results/table2/.

  python experiments/reproduce_table2.py [--out results] [--quick]
"""
import sys

from reproduce import main

if __name__ == "__main__":
  sys.argv[1:1] = ["table2"]
  main()
