"""The ``iictrl`` command line."""

import argparse
import sys

__all__ = ["main"]


def _positive_float(text):
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}")
    if not val > 0 or val == float("inf"):
        raise argparse.ArgumentTypeError(f"must be > 0 and finite, got "
                                         f"{text}")
    return val


def _seed(text):
    try:
        val = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
    if val < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {val}")
    return val


def build_parser():
    """The argument parser of ``iictrl``."""
    from .reproduce import FIGURES
    parser = argparse.ArgumentParser(
        prog="iictrl",
        description="I&I adaptive control with σ-modification: reproduce "
                    "the paper's studies.")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser(
        "reproduce", help="run a figure of the paper and write PNG, CSV "
                          "and JSON files")
    rep.add_argument("figure", choices=list(FIGURES) + ["all"],
                     help="fig2: MDS, Δ = 0; fig3: MDS, Gaussian Δ; all")
    rep.add_argument("--out", required=True, help="output folder")
    rep.add_argument("--seed", type=_seed, default=0,
                     help="noise seed (default 0)")
    rep.add_argument("--horizon", type=_positive_float, default=None,
                     help="simulated time [s] (default: the paper's 30 s)")
    return parser


def main(argv=None):
    """Entry point of the ``iictrl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "reproduce":
        from .reproduce import FIGURES, reproduce_mds
        figs = FIGURES if args.figure == "all" else (args.figure,)
        for fig in figs:
            reproduce_mds(fig, args.out, seed=args.seed,
                          horizon=args.horizon)
        print(f"wrote {', '.join(figs)} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
