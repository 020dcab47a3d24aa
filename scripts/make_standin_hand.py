"""Regenerate ttp_rl's stand-in hand asset (ttp_rl/assets/hand/standin_right_v1.{safetensors,json}).

Usage: python scripts/make_standin_hand.py [--out DIR]
The generator is deterministic; tests/hand/test_standin.py checks the shipped file against it.
"""

from __future__ import annotations

import argparse

from ttp_rl.hand.standin import write_standin_asset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="output folder (default: the package assets)")
    args = parser.parse_args()
    path, sidecar = write_standin_asset(args.out)
    print(f"wrote {path} and {sidecar}")


if __name__ == "__main__":
    main()
