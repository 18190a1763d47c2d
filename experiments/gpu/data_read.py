# GPU-host run of the cache read benchmark (format 1 npz vs format 2 raw record): pairs/s per
# DataLoader worker count on the host's CPU cores, pairs rendered once on cuda:0 (CPU with --smoke).
"""python3 experiments/gpu/data_read.py --out DIR [--smoke]

Writes DIR/read_bench.csv (normals, 256 and 512, workers 0/2/4) and DIR/read_bench_raytrace.csv
(raytrace, 256 and 512, workers 0/4) and prints both tables. ~90 s on a 16-core host.
"""
import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data_format"))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import read_bench  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--smoke", action="store_true", help="CPU, 32x32, 0 workers, a fraction of a second")
    args = ap.parse_args()
    if args.smoke:
        common = ["--device", "cpu", "--resolutions", "32", "--workers", "0", "--n", "4", "--seconds", "0.1",
                  "--repeats", "1", "--out", args.out]
        read_bench.main(common)
        read_bench.main(common + ["--target", "raytrace"])
        return
    common = ["--device", "cuda:0", "--resolutions", "256", "512", "--n", "24", "--seconds", "1.0",
              "--repeats", "2", "--out", args.out]
    read_bench.main(common + ["--workers", "0", "2", "4"])
    read_bench.main(common + ["--workers", "0", "4", "--target", "raytrace"])


if __name__ == "__main__":
    main()
