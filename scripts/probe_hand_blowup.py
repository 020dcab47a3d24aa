"""How often the Inspire hand blows up under noisy hand targets, with and without a cap on the
hand target's change per control step (the probe behind README's "tendon blow-up" paragraph).

    python scripts/probe_hand_blowup.py SoftHard --sigma 0.3 --episodes 12 --caps none,0.1,0.05
    python scripts/probe_hand_blowup.py PickPlaceChips --checkpoint RUN_DIR --episodes 10 \
        --tendon-damping 0,1000     # a post-trained policy, the mimic tendons damped or not

The task's scripted expert runs with N(0, sigma) noise added to its unified hand targets (the
franka_inspire embodiment's dims 20-25: thumb yaw, thumb pitch, four fingers; rad), and, per
cap, each step's hand target moved at most ``cap`` rad from the previous step's (``none``: no
cap); the same seeded episodes for every cap (``--max-steps`` long). The last line printed is one
JSON object: per cap the episodes truncated as ``physics_unstable``, the success rate and the
wall time.

``--checkpoint``: run that post-trained policy (``ttp_rl.envs.evaluate``) instead of the noisy
expert, on the task's ID split. ``--tendon-damping D1,D2,..``: build the hand's mimic tendons
with that damping (SAPIEN's URDF loader gives them stiffness 1e5 and none; measured 2026-12-22 on
the post-trained PickPlaceChips TTP, 10 episodes: 7 blew up undamped, 0 at 1000, while the
expert's success fell from 10/10 to 8/10 there); one result per damping value.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

HAND_DIMS = slice(20, 26)  # franka_inspire's unified hand slot (ttp_rl.spaces.embodiments)


def noisy_expert(spec, *, sigma: float, cap: float | None, seed: int):
    """The task's expert with hand-target noise and an optional per-step cap on its change."""
    from ttp_rl import keys

    expert = spec.make_expert(seed=seed, embodiment=spec.embodiment)
    gen = torch.Generator().manual_seed(seed)
    prev: list[torch.Tensor] = []

    def policy(td):
        td = expert(td)
        a = td.get(keys.ACTION_KEY).clone()  # [200]
        hand = a[..., HAND_DIMS] + sigma * torch.randn(a[..., HAND_DIMS].shape, generator=gen)
        if cap is not None and prev:
            hand = prev[0] + (hand - prev[0]).clamp(-cap, cap)
        prev[:] = [hand.clone()]
        a[..., HAND_DIMS] = hand
        td.set(keys.ACTION_KEY, a)
        return td

    return policy


def main(argv=None) -> dict:
    from ttp_rl.envs.evaluate import evaluate_policy
    from ttp_rl.envs.tasks import get_task

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("task")
    p.add_argument("--sigma", type=float, default=0.3)
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--max-steps", type=int, default=120)
    p.add_argument("--caps", default="none,0.1,0.05")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", default=None, help="a post-trained policy instead of the expert")
    p.add_argument("--tendon-damping", default="none",
                   help="comma-separated mimic-tendon dampings to compare (none: as built)")
    args = p.parse_args(argv)
    spec = get_task(args.task)
    if args.tendon_damping != "none":
        return _tendon_probe(spec, args)
    if spec.embodiment != "franka_inspire":
        p.error(f"{args.task}: embodiment {spec.embodiment!r}, the probe is for franka_inspire")
    caps = [None if c == "none" else float(c) for c in args.caps.split(",")]
    out = {}
    for cap in caps:
        t0 = time.perf_counter()
        rep = evaluate_policy(
            lambda cap=cap: noisy_expert(spec, sigma=args.sigma, cap=cap, seed=args.seed),
            splits={"id": spec.env_id}, episodes=args.episodes, seed=args.seed,
            metrics=spec.metrics, env_kwargs={"max_episode_steps": args.max_steps})
        split = rep["splits"]["id"]
        out[str(cap)] = {"physics_unstable": split["faults"]["physics_unstable"],
                         "success_rate": split["success_rate"]["mean"],
                         "wall_s": round(time.perf_counter() - t0, 1)}
    result = {"task": spec.name, "sigma": args.sigma, "episodes": args.episodes,
              "max_steps": args.max_steps, "caps": out}
    sys.stdout.write(json.dumps(result) + "\n")
    return result


def _damped_tendons(damping: float | None):
    """Make SAPIEN build every fixed tendon with ``damping`` (None: as it builds them)."""
    import sapien

    cls = sapien.physx.PhysxArticulation
    original = getattr(cls, "_ttp_original_create_fixed_tendon", cls.create_fixed_tendon)
    cls._ttp_original_create_fixed_tendon = original

    def create(self, *a, **k):
        if damping is not None:
            k["damping"] = damping
        return original(self, *a, **k)

    cls.create_fixed_tendon = create


def _tendon_probe(spec, args) -> dict:
    from ttp_rl.envs.evaluate import evaluate_policy, evaluate_task

    out = {}
    for value in args.tendon_damping.split(","):
        damping = None if value == "none" else float(value)
        _damped_tendons(damping)
        t0 = time.perf_counter()
        if args.checkpoint is not None:
            import torch

            rep = evaluate_task(spec.name, policy=args.checkpoint, episodes=args.episodes,
                                seed=args.seed, split="id", autocast_dtype=torch.bfloat16)
        else:
            rep = evaluate_policy(
                lambda: spec.make_expert(seed=args.seed, embodiment=spec.embodiment),
                splits={"id": spec.env_id}, episodes=args.episodes, seed=args.seed,
                metrics=spec.metrics, env_kwargs={"max_episode_steps": args.max_steps})
        split = rep["splits"]["id"]
        out[value] = {"physics_unstable": split["faults"]["physics_unstable"],
                      "success_rate": split["success_rate"]["mean"],
                      "wall_s": round(time.perf_counter() - t0, 1)}
    result = {"task": spec.name, "episodes": args.episodes, "checkpoint": args.checkpoint,
              "tendon_damping": out}
    sys.stdout.write(json.dumps(result) + "\n")
    return result


if __name__ == "__main__":
    main()
