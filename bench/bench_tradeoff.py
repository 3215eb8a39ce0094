"""The speed-accuracy trade-off study (same as ``deformtet bench tradeoff``).

    PYTHONPATH=. python bench/bench_tradeoff.py --quick          # under 10 min on 2 cores
    PYTHONPATH=. python bench/bench_tradeoff.py --out docs/tradeoff   # the committed full run

Writes REPORT.md, one CSV and JSON per table and PNG plots into the output folder; see
``deformtet/pipeline/study/`` for what each part measures.
"""
import sys

from deformtet.pipeline.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "tradeoff", *sys.argv[1:]]))
