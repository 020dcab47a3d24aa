"""The process :mod:`soak_kill` kills: runs one piece of ttp_rl's long work, optionally killing
itself with SIGKILL at a chosen point inside a checkpoint write.

    python benchmarks/_soak_child.py pretrain <recipe overrides ...>
    python benchmarks/_soak_child.py dataset CACHE_DIR EPISODES
    python benchmarks/_soak_child.py demos CACHE_DIR TASK EPISODES SEED

``SOAK_KILL_AT=<point>:<n>`` makes the n-th occurrence (in this process) of a checkpoint-write
point end the process group with SIGKILL, as an OOM kill or a power cut would, at an instant a
timer from outside almost never hits:

- ``save_file.<k>``: the k-th tensor file of the checkpoint (1 model, 2 optimizer, 3 extra) is
  written and cut to half its size, then the kill;
- ``publish.before`` / ``publish.after``: just before / after the staged directory is renamed
  to ``step_<N>``;
- ``latest``: after the ``latest`` pointer's temporary file is written, before it replaces the
  pointer;
- ``prune``: in the middle of deleting an old checkpoint.

The hooks live here, in the harness: the library has no fault-injection code.
"""

from __future__ import annotations

import os
import runpy
import shutil
import signal
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _die() -> None:
    os.killpg(os.getpgid(0), signal.SIGKILL)


def _install_hooks(spec: str) -> None:
    point, _, nth = spec.rpartition(":")
    nth = int(nth)
    seen = {"n": 0}

    def hit() -> bool:
        seen["n"] += 1
        return seen["n"] == nth

    from ttp_rl.train import checkpoint as ck

    if point.startswith("save_file."):
        which = int(point.split(".")[1])
        real = ck.save_file
        calls = {"n": 0}

        def save_file(tensors, path, *a, **kw):
            real(tensors, path, *a, **kw)
            calls["n"] += 1
            if calls["n"] % 3 == which % 3 and hit():
                size = os.path.getsize(path)
                with open(path, "r+b") as f:
                    f.truncate(size // 2)
                _die()

        ck.save_file = save_file
    elif point.startswith("publish."):
        real_replace = os.replace

        def replace(src, dst, *a, **kw):
            staged = Path(src).name.startswith(".step_") and Path(dst).name.startswith("step_")
            if staged and point == "publish.before" and hit():
                _die()
            real_replace(src, dst, *a, **kw)
            if staged and point == "publish.after" and hit():
                _die()

        os.replace = replace
    elif point == "latest":
        real_write = ck._atomic_write_text

        def atomic_write_text(path, text):
            if hit():
                import tempfile

                fd, _ = tempfile.mkstemp(dir=Path(path).parent, prefix=f".{Path(path).name}.",
                                         suffix=".tmp")
                os.write(fd, text.encode())
                os.close(fd)
                _die()
            real_write(path, text)

        ck._atomic_write_text = atomic_write_text
    elif point == "prune":
        real_rmtree = shutil.rmtree

        def rmtree(path, *a, **kw):
            p = Path(path)
            if ".trash-" in p.name and p.is_dir() and hit():
                files = sorted(f for f in p.iterdir() if f.is_file())
                if files:
                    files[0].unlink()
                _die()
            real_rmtree(path, *a, **kw)

        shutil.rmtree = rmtree
    else:
        raise SystemExit(f"SOAK_KILL_AT={spec!r}: unknown point {point!r}")


def main(argv: list[str]) -> None:
    if os.environ.get("SOAK_KILL_AT"):
        _install_hooks(os.environ["SOAK_KILL_AT"])
    kind, args = argv[0], argv[1:]
    if kind == "pretrain":
        recipe = ROOT / "recipes" / "pretrain_bc.py"
        sys.argv = [str(recipe), *args]
        runpy.run_path(str(recipe), run_name="__main__")
    elif kind == "dataset":  # the embedded dataset's first-use generation, at a small size
        import logging

        from ttp_rl.data import synthetic
        from ttp_rl.data.samples import TactileChunkDataset

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
        synthetic.DEFAULT_EPISODES = int(args[1])
        root = synthetic.ensure_default_dataset(args[0])
        TactileChunkDataset(root, split="train", chunk=8, history=2, stride=2)  # its frame cache
    elif kind == "demos":
        import logging

        from ttp_rl.envs.demo_cache import ensure_demos

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
        ensure_demos(args[1], episodes=int(args[2]), seed=int(args[3]),
                     env_kwargs={"obs_mode": "state"}, cache_dir=args[0])
    else:
        raise SystemExit(f"unknown kind {kind!r}: expected pretrain | dataset | demos")


if __name__ == "__main__":
    main(sys.argv[1:])
