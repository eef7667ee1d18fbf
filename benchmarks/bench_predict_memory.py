"""Peak memory of `qseg-train predict` per image pixel, for each architecture at its default widths.

Each (arch, encoder, size) runs in a fresh process: the model is built (random weights, eval mode)
and run once on a 64x64 image, then the peak resident size (ru_maxrss) is read before and after
`train.predict.predict_image` on a random RGB image of the size.  The bytes per pixel are the slope
between the two sizes (what the baseline and the fixed costs do not explain).  A sparse model with
random weights activates whatever its argmax says; `--all-mixed` makes every node "mixed" (each
level fully active: the sparse decoder's worst case).  Prints a table and writes
benchmarks/out/predict_memory.json; train.predict_budget.BYTES_PER_PIXEL holds the numbers.
Usage (~2 min on one core):
    OMP_NUM_THREADS=1 python benchmarks/bench_predict_memory.py
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

OUT = Path(__file__).resolve().parent / "out" / "predict_memory.json"
SIZES = ((1216, 352), (2432, 704))
MODELS = (("sparse", "resnet18"), ("dense", "resnet18"), ("dense-lite", "resnet18"), ("sparse", "resnet50"),
          ("dense", "resnet50"), ("dense-lite", "resnet50"))

CHILD = """
import resource, sys
import numpy as np, torch
torch.set_num_threads(1)
from train.config import ModelConfig
from train.model import build_model
from train.predict import predict_image
arch, encoder, w, h, mixed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1"
model = build_model(ModelConfig(arch=arch, encoder=encoder)).eval()
if mixed and arch == "sparse":  # every node 'mixed': each level's head says class 4
    for name, p in model.named_parameters():
        if "head" in name and name.endswith("bias"):
            with torch.no_grad():
                p.zero_()
                p[-1] = 1e3
rng = np.random.default_rng(0)
with torch.no_grad():
    predict_image(model, rng.integers(0, 256, (64, 64, 3), dtype=np.uint8), 6, torch.device("cpu"))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    predict_image(model, rng.integers(0, 256, (h, w, 3), dtype=np.uint8), 6, torch.device("cpu"))
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(before * 1024, after * 1024)
"""


def peak(arch: str, encoder: str, width: int, height: int, mixed: bool) -> tuple[int, int]:
    done = subprocess.run([sys.executable, "-c", CHILD, arch, encoder, str(width), str(height), str(int(mixed))],
                          capture_output=True, text=True, check=True)
    before, after = map(int, done.stdout.split())
    return before, after


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all-mixed", action="store_true", help="sparse: every node active (worst case)")
    args = parser.parse_args()
    rows = []
    for arch, encoder in MODELS:
        grown = []
        for w, h in SIZES:
            before, after = peak(arch, encoder, w, h, args.all_mixed)
            grown.append(after - before)
        (w0, h0), (w1, h1) = SIZES
        slope = (grown[1] - grown[0]) / (w1 * h1 - w0 * h0)
        rows.append({"arch": arch, "encoder": encoder, "grown_bytes": grown, "bytes_per_pixel": round(slope, 1)})
        print(f"{arch:>10} {encoder:>8}: +{grown[0] / 2**20:7.1f} MiB at {w0}x{h0}, +{grown[1] / 2**20:7.1f} MiB at "
              f"{w1}x{h1}: {slope:6.0f} bytes/px", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"sizes": SIZES, "all_mixed": args.all_mixed, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
