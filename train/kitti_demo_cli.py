"""`python -m train.kitti_demo_cli prior|score|report KITTI_OUT`: the steps of `make kitti-demo` after training.

A module of its own so that the scoring (`train.kitti_demo`) and the report (`train.kitti_report`, which
reads the scoring's results) do not import each other.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from train.data import ShardDataError
from train.kitti_demo import KittiDemoError, build_prior, score_run
from train.kitti_report import write_report

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.kitti_demo_cli", description=__doc__.splitlines()[0])
    parser.add_argument("step", choices=("prior", "score", "report"))
    parser.add_argument("out", type=Path)
    parser.add_argument("--real-data", type=Path, default=Path("../shared/realdata"))
    args = parser.parse_args(argv)
    if not args.out.is_dir():
        raise KittiDemoError(f"{args.out}: no such directory")
    try:
        if args.step == "prior":
            info = build_prior(args.out)
            print(f"{args.out / 'prior.npz'}: majority class of {info['frames']} training label maps")
        elif args.step == "score":
            report = score_run(args.out, args.real_data)
            print(f"{args.out / 'scores.json'}: {len(report['frames'])} GT frames, prior + {report['archs']}")
        else:
            print(write_report(args.out))
    except (ShardDataError, OSError, KeyError, ValueError) as exc:
        raise KittiDemoError(f"kitti-demo {args.step}: {exc}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
