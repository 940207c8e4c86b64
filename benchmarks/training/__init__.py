"""The training benchmarks of benchmarks/train_throughput.py, one module each (a2c, breakdown, bc,
cache, stages; env_only the a2c baseline, common what they share), each documenting the JSON
fields it writes."""

import os
import sys

# benchmarks/_common.py, the helpers every benchmark script shares, importable as `_common`
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
