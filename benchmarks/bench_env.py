"""Speed of TactilePlugIn-v1 through ManiSkillTactileEnv (TorchRL, touch on) vs ManiSkill's own
PlugCharger-v1 through its gymnasium API, in one process with the same sim settings.

    python benchmarks/bench_env.py            # full (state, then camera)
    python benchmarks/bench_env.py --quick    # short runs

Both envs: one env, CPU physics (physx_cpu), 100 Hz sim / 20 Hz control, the same robot
(panda_wristcam) and controller (pd_joint_delta_pos), uniform random arm actions with the gripper closed, auto-reset. Runs
alternate between the two envs (``--repeats`` times) and the best run of each is kept, which damps
the noise of a shared machine. Besides the throughputs it reports, per TactilePlugIn step, the
time in the tactile sensor (contact read-out + gel model + projection to 351 taxels) and in the
wrapper (TorchRL and ManiSkillTactileEnv: everything outside ManiSkill's own step and the sensor).

The LAST line printed is one JSON object:
``{"plugcharger_steps_per_s", "tactile_plugin_steps_per_s", "ratio", "sensor_us_per_step",
"wrapper_us_per_step", "camera": {the same for obs_mode="rgb"}}``.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

COMMON = dict(
    num_envs=1,
    sim_backend="physx_cpu",
    render_backend="cpu",
    control_mode="pd_joint_delta_pos",
    robot_uids="panda_wristcam",
)


class _Timer:
    """Wraps ``obj.name`` and accumulates the seconds spent in it."""

    def __init__(self, obj, name: str) -> None:
        self.total, self.obj, self.name = 0.0, obj, name
        self.inner = getattr(obj, name)

        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return self.inner(*args, **kwargs)
            finally:
                self.total += time.perf_counter() - t

        setattr(obj, name, timed)


def _grip_closed(action: torch.Tensor) -> torch.Tensor:
    """Random arm motion with the gripper commanded closed (the plug stays in TactilePlugIn's
    hand, so neither env spends the run resetting)."""
    action = action.clone()
    action[-1] = -1.0
    return action


def bench_plugcharger(env, steps: int, seed: int) -> float:
    env.reset(seed=seed)
    space = env.action_space
    space.seed(seed)
    actions = [_grip_closed(torch.as_tensor(space.sample())) for _ in range(steps)]
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if bool(term.any() or trunc.any()):
            env.reset()
    return steps / (time.perf_counter() - t)


def bench_tactile(env, steps: int, seed: int) -> dict:
    from ttp_rl import keys

    env.set_seed(seed)
    td = env.reset()
    torch.manual_seed(seed)
    actions = [_grip_closed(env.action_spec.rand()) for _ in range(steps)]
    ms = env.ms_env
    timers = {
        # ManiSkill's own work: stepping, the task's evaluation, rendering (rgb mode only)
        "core": [_Timer(ms, "_step_action"), _Timer(ms, "get_info"), _Timer(ms, "get_obs")],
        "capture": [_Timer(ms.tactile, "capture")],  # runs inside _step_action
        "projector": [_Timer(env.projector, "forward")],
    }
    t = time.perf_counter()
    for a in actions:
        td.set(keys.ACTION_KEY, a)
        _, td = env.step_and_maybe_reset(td)
    total = time.perf_counter() - t
    capture = timers["capture"][0].total
    core = sum(x.total for x in timers["core"]) - capture  # ManiSkill's step without the sensor
    sensor = capture + timers["projector"][0].total
    for group in timers.values():
        for x in group:
            setattr(x.obj, x.name, x.inner)
    return {
        "steps_per_s": steps / total,
        "sensor_us_per_step": sensor / steps * 1e6,
        "wrapper_us_per_step": (total - core - sensor) / steps * 1e6,
    }


def run(obs_mode: str, steps: int, repeats: int, seed: int) -> dict:
    import gymnasium as gym

    from ttp_rl.envs import ManiSkillTactileEnv
    from ttp_rl.envs.tasks import task_module

    task_module("PlugCharger-v1")
    ref = gym.make("PlugCharger-v1", obs_mode=obs_mode, **COMMON)
    ours = ManiSkillTactileEnv(
        "TactilePlugIn-v1",
        obs_mode=obs_mode,
        control_mode=COMMON["control_mode"],
        env_kwargs={"robot_uids": COMMON["robot_uids"]},
    )
    # warm-up (first steps allocate)
    bench_plugcharger(ref, min(steps, 20), seed)
    bench_tactile(ours, min(steps, 20), seed)
    best_ref, best_ours = 0.0, None
    for r in range(repeats):
        best_ref = max(best_ref, bench_plugcharger(ref, steps, seed + r))
        res = bench_tactile(ours, steps, seed + r)
        if best_ours is None or res["steps_per_s"] > best_ours["steps_per_s"]:
            best_ours = res
    ref.close()
    ours.close()
    return {
        "plugcharger_steps_per_s": round(best_ref, 1),
        "tactile_plugin_steps_per_s": round(best_ours["steps_per_s"], 1),
        "ratio": round(best_ours["steps_per_s"] / best_ref, 3),
        "sensor_us_per_step": round(best_ours["sensor_us_per_step"], 1),
        "wrapper_us_per_step": round(best_ours["wrapper_us_per_step"], 1),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs")
    parser.add_argument("--steps", type=int, default=None, help="steps per state run")
    parser.add_argument("--camera-steps", type=int, default=None, help="steps per camera run")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--no-camera", action="store_true", help="skip the camera figures")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    steps = args.steps or (300 if args.quick else 2000)
    cam_steps = args.camera_steps or (15 if args.quick else 100)
    repeats = args.repeats or (2 if args.quick else 3)
    torch.set_num_threads(1)
    result = run("state", steps, repeats, args.seed)
    print("state:", result, flush=True)
    if not args.no_camera:
        result["camera"] = run("rgb", cam_steps, max(1, repeats - 1), args.seed)
        print("camera:", result["camera"], flush=True)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
