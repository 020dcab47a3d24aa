"""Benchmark of the rerun logging layer: size and logging cost per step of a rollout file.

Logs a ``--steps``-step rollout (default 200) with everything :func:`ttp_rl.viz.log_rollout`
draws per control step: ``--cameras`` RGB views of ``--image-size`` pixels, measured touch on both
hands, the predicted action chunk ``[K, 200]`` (trajectory + slot scalars) and tactile chunk
``[K, 2, 351]`` (hands + chunk images), the executed action, ``--contacts`` contact arrows, two
metrics and success. ``--data random`` (default): random values in range, incompressible, so
the size is an upper bound; ``--data sparse``: smooth images and touch on ~5 % of the taxels,
closer to real data. ``--jpeg-quality Q`` JPEG-compresses the camera images. ``--embodiment human_mano`` poses the hand model from the state and the
chunk every step (the dearest path); the default robot embodiment uses the rest-hand display.

``ms_per_step`` is the wall time of ``log_rollout`` (including closing the file) divided by the
steps, after building the hand meshes (``setup_s``, once per logger). The LAST line printed is a
JSON object with ``rrd_bytes``, ``ms_per_step``, ``steps`` and the settings.

    python benchmarks/bench_viz.py [--steps 200] [--chunk 32] [--embodiment franka_inspire]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from ttp_rl.train.precision import cpu_info


def make_rollout(
    *, steps: int, chunk: int, cameras: int, size: int, contacts: int, seed: int, data: str
) -> dict:
    g = torch.Generator().manual_seed(seed)
    if data == "random":  # incompressible: an upper bound on the size
        images = torch.randint(0, 256, (cameras, steps, 3, size, size), dtype=torch.uint8, generator=g)
        tactile = torch.rand(steps, 2, 351, generator=g)
        pred_tactile = torch.rand(steps, chunk, 2, 351, generator=g)
    elif data == "sparse":  # closer to real data: smooth images, touch on ~5 % of the taxels
        yy, xx = torch.meshgrid(torch.linspace(0, 1, size), torch.linspace(0, 1, size), indexing="ij")
        base = torch.stack([xx, yy, (xx + yy) / 2])  # [3, H, W]
        shift = torch.linspace(0, 0.3, steps)[:, None, None, None]
        noise = 0.02 * torch.rand(cameras, steps, 3, size, size, generator=g)
        images = ((base + shift + noise).clamp(0, 1) * 255).to(torch.uint8)  # [V, T, 3, H, W]
        active = torch.rand(steps, 2, 351, generator=g) < 0.05
        tactile = torch.rand(steps, 2, 351, generator=g) * active
        pred_tactile = tactile[:, None].expand(steps, chunk, 2, 351).clone()
    else:
        raise ValueError(f"--data must be 'random' or 'sparse', got {data!r}")
    return {
        "images": {f"cam{i}": images[i] for i in range(cameras)},
        "tactile": tactile,
        "tactile_available": torch.ones(steps, 2, dtype=torch.bool),
        "state": torch.randn(steps, 200, generator=g) * 0.1,
        "action": torch.randn(steps, 200, generator=g) * 0.1,
        "pred_action": torch.randn(steps, chunk, 200, generator=g) * 0.1,
        "pred_tactile": pred_tactile,
        "contact_points": torch.rand(steps, contacts, 3, generator=g),
        "contact_forces": torch.rand(steps, contacts, 3, generator=g) * 10,
        "metrics": {"distance": torch.rand(steps, generator=g), "force": torch.rand(steps, generator=g)},
        "success": torch.arange(steps) > steps // 2,
        "instruction": "insert the plug into the socket",
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--chunk", type=int, default=32)
    parser.add_argument("--cameras", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--contacts", type=int, default=16)
    parser.add_argument("--embodiment", default="franka_inspire")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads (logging runs beside training: 1)")
    parser.add_argument("--data", default="random", choices=("random", "sparse"))
    parser.add_argument("--jpeg-quality", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from ttp_rl.viz.hands import TactileHands
    from ttp_rl.viz.rollout import log_rollout

    data = make_rollout(steps=args.steps, chunk=args.chunk, cameras=args.cameras,
                        size=args.image_size, contacts=args.contacts, seed=args.seed, data=args.data)
    t0 = time.perf_counter()
    hands = TactileHands()
    import rerun  # noqa: F401  (import cost is not per step)

    setup_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rollout.rrd"
        t0 = time.perf_counter()
        log_rollout(path, **data, embodiment=args.embodiment, hands=hands,
                    jpeg_quality=args.jpeg_quality)
        wall = time.perf_counter() - t0
        size = path.stat().st_size
    result = {
        "rrd_bytes": size,
        "ms_per_step": round(wall / args.steps * 1000.0, 3),
        "steps": args.steps,
        "bytes_per_step": round(size / args.steps),
        "setup_s": round(setup_s, 3),
        "chunk": args.chunk,
        "cameras": args.cameras,
        "image_size": args.image_size,
        "contacts": args.contacts,
        "embodiment": args.embodiment,
        "threads": args.threads,
        "data": args.data,
        "jpeg_quality": args.jpeg_quality,
        "machine": cpu_info(),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
