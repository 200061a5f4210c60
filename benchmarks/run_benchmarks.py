"""Performance suite of the cost backends (same as ``casadi-codesign bench``).

    python benchmarks/run_benchmarks.py --quick --out out/benchmarks

Writes ``bench.json`` (``evaluation``: {backend: {N: seconds per evaluation}},
``optimization``: rows of whole optimizations), ``bench.md`` and ``bench.png``.
All ratios come from one run on one machine; see ``casadi_codesign/benchmark.py``.
"""

import sys

from casadi_codesign.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
