"""The waf study (see kctss_jax/studies/waf.py): writes results/waf/.

  python experiments/reproduce_waf.py [--out results] [--quick]
"""
import sys

from reproduce import main

if __name__ == "__main__":
  sys.argv[1:1] = ["waf"]
  main()
