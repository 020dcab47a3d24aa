"""Regenerate ttp_rl's shipped taxel layout (ttp_rl/assets/tactile/taxel_layout_v1.*).

Builds the right hand's layout from ttp_rl's stand-in hand with the deterministic algorithm of
:mod:`ttp_rl.spaces.taxel_build`, derives the left hand's (same indices and uv; rest positions,
normals and areas from the stand-in left hand, its mirror image) and writes both.

    python scripts/make_taxel_layout.py                 # rewrite the shipped asset
    python scripts/make_taxel_layout.py --out /tmp/x    # write elsewhere
    python scripts/make_taxel_layout.py --mano-dir DIR  # build from your MANO files instead
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from ttp_rl.spaces.taxel_build import LAYOUT_VERSION, build_shipped_layouts
from ttp_rl.spaces.taxels import save_taxel_layouts

_DEFAULT_OUT = Path(__file__).resolve().parent.parent / "ttp_rl" / "assets" / "tactile"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=_DEFAULT_OUT, help="output folder")
    parser.add_argument(
        "--mano-dir", type=Path, default=None, help="folder with MANO_{RIGHT,LEFT}.pkl"
    )
    args = parser.parse_args(argv)
    layouts, meta = build_shipped_layouts(mano_dir=args.mano_dir)
    st, js = save_taxel_layouts(layouts, args.out, meta=meta)
    print(f"wrote {st} and {js} (layout {LAYOUT_VERSION}, source {meta['source_hand']})")


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main()
