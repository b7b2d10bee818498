"""The table1 study (see kctss_jax/studies/table1.py): writes results/table1/.

  python experiments/reproduce_table1.py [--out results] [--quick]
"""
import sys

from reproduce import main

if __name__ == "__main__":
  sys.argv[1:1] = ["table1"]
  main()
