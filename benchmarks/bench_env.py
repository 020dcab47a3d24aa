"""Speed of TactilePlugIn-v1 through ManiSkillTactileEnv (TorchRL, touch on) vs ManiSkill's own
PlugCharger-v1 through its gymnasium API, in one process with the same sim settings.

    python benchmarks/bench_env.py            # full (state, then camera)
    python benchmarks/bench_env.py --quick    # short runs

Both envs: one env, CPU physics (physx_cpu), 100 Hz sim / 20 Hz control, the same robot
(panda_wristcam) and controller (pd_joint_delta_pos), 200-step episodes (PlugCharger-v1's
registered length; TactilePlugIn-v1 registers 150), the same uniform random arm action stream with
the gripper closed, auto-reset. What each figure includes:

- PlugCharger-v1: ``env.step`` (controller, physics, its evaluation, dense reward, the flattened
  state observation) and its resets (every 200 steps);
- TactilePlugIn-v1: ``step_and_maybe_reset`` (TorchRL's step, ``step_mdp`` and reset check,
  ManiSkillTactileEnv's observation/info/fault handling, the task's evaluation, the tactile
  sensor) and its resets (every 200 steps, or when the plug is dropped: the task's ``fail``).

Runs alternate between the two envs (``--repeats`` times); each pair of neighbouring runs gives a
ratio, and the medians over the repeats are reported, which damps the noise of a shared machine.
Throughputs are wall clock; the ``cpu_*`` figures use the thread's CPU time, which other processes
on a busy machine disturb less. Per TactilePlugIn step it also reports the time in the tactile
sensor (contact read-out + gel model + projection to 351 taxels), in the wrapper (TorchRL and
ManiSkillTactileEnv: everything outside ManiSkill's own step / evaluation / reset and the sensor)
and in ManiSkill's resets, plus the resets per 1000 steps of both envs.

The LAST line printed is one JSON object:
``{"plugcharger_steps_per_s", "tactile_plugin_steps_per_s", "ratio", "sensor_us_per_step",
"wrapper_us_per_step", "reset_us_per_step", "cpu_ratio", "plugcharger_resets_per_1k",
"tactile_plugin_resets_per_1k", "repeats", "camera": {the same for obs_mode="rgb"}}``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

COMMON = dict(
    num_envs=1,
    sim_backend="physx_cpu",
    render_backend="cpu",
    control_mode="pd_joint_delta_pos",
    robot_uids="panda_wristcam",
)
EPISODE_STEPS = 200  # PlugCharger-v1's registered max_episode_steps


class _Group:
    """Seconds spent in a set of wrapped methods, outermost calls only (nested calls of the
    group, e.g. ``get_obs`` inside ``reset``, are not counted twice)."""

    def __init__(self, targets) -> None:
        self.total, self.depth, self._undo = 0.0, 0, []
        for obj, name in targets:
            self._wrap(obj, name)

    def _wrap(self, obj, name: str) -> None:
        inner = getattr(obj, name)

        def timed(*args, **kwargs):
            self.depth += 1
            t = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.depth -= 1
                if self.depth == 0:
                    self.total += time.perf_counter() - t

        setattr(obj, name, timed)
        self._undo.append((obj, name, inner))

    def restore(self) -> None:
        for obj, name, inner in reversed(self._undo):
            setattr(obj, name, inner)


def _grip_closed(action: torch.Tensor) -> torch.Tensor:
    """Random arm motion with the gripper commanded closed (the plug stays in TactilePlugIn's
    hand most of the time, so neither env spends the run resetting)."""
    action = action.clone()
    action[-1] = -1.0
    return action


def _actions(space, steps: int, seed: int) -> list[torch.Tensor]:
    """The action stream of a run: the same for both envs (same space, same seed)."""
    space.seed(seed)
    return [
        _grip_closed(torch.as_tensor(space.sample(), dtype=torch.float32)) for _ in range(steps)
    ]


def bench_plugcharger(env, steps: int, seed: int) -> dict:
    env.reset(seed=seed)
    actions = _actions(env.unwrapped.single_action_space, steps, seed)
    resets = 0
    t, c = time.perf_counter(), time.thread_time()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if bool(term.any() or trunc.any()):
            env.reset()
            resets += 1
    cpu, wall = time.thread_time() - c, time.perf_counter() - t
    return {"steps_per_s": steps / wall, "cpu_us": cpu / steps * 1e6, "resets": resets}


def bench_tactile(env, steps: int, seed: int) -> dict:
    from ttp_rl import keys

    env.set_seed(seed)
    td = env.reset()
    actions = _actions(env.ms_env.single_action_space, steps, seed)
    ms = env.ms_env
    # ManiSkill's own work: stepping, the task's evaluation (through get_info, or the task's
    # evaluate_unbatched where the env reads its info so), resets, rendering (rgb mode only)
    core_targets = [(ms, "_step_action"), (ms, "get_info"), (ms, "get_obs"), (ms, "reset")]
    if hasattr(ms, "evaluate_unbatched"):
        core_targets.append((ms, "evaluate_unbatched"))
    core = _Group(core_targets)
    reset = _Group([(ms, "reset")])
    capture = _Group([(ms.tactile_sensors, "capture")])  # runs inside _step_action
    projector = _Group([(proj, "forward") for proj in env.projectors.values()])
    resets = 0
    t, c = time.perf_counter(), time.thread_time()
    for a in actions:
        td.set(keys.ACTION_KEY, a)
        out, td = env.step_and_maybe_reset(td)
        resets += bool(out.get(("next", "done")))
    cpu, total = time.thread_time() - c, time.perf_counter() - t
    for group in (projector, capture, reset, core):  # the reverse of their wrapping
        group.restore()
    sensor = capture.total + projector.total
    ms_core = core.total - capture.total  # ManiSkill's step without the sensor
    return {
        "steps_per_s": steps / total,
        "cpu_us": cpu / steps * 1e6,
        "resets": resets,
        "sensor_us_per_step": sensor / steps * 1e6,
        "wrapper_us_per_step": (total - ms_core - sensor) / steps * 1e6,
        "reset_us_per_step": reset.total / steps * 1e6,
    }


def run(obs_mode: str, steps: int, repeats: int, seed: int, fast_step: bool = False) -> dict:
    import gymnasium as gym

    from ttp_rl.envs import ManiSkillTactileEnv
    from ttp_rl.envs.tasks import task_module

    task_module("PlugCharger-v1")
    ref = gym.make("PlugCharger-v1", obs_mode=obs_mode, max_episode_steps=EPISODE_STEPS, **COMMON)
    ours = ManiSkillTactileEnv(
        "TactilePlugIn-v1",
        obs_mode=obs_mode,
        control_mode=COMMON["control_mode"],
        max_episode_steps=EPISODE_STEPS,
        env_kwargs={"robot_uids": COMMON["robot_uids"]},
        fast_step=fast_step,
    )
    # warm-up (first steps allocate)
    bench_plugcharger(ref, min(steps, 20), seed)
    bench_tactile(ours, min(steps, 20), seed)
    refs, tacs = [], []
    for r in range(repeats):
        refs.append(bench_plugcharger(ref, steps, seed + r))
        tacs.append(bench_tactile(ours, steps, seed + r))
    ref.close()
    ours.close()

    def med(runs, key):
        return statistics.median(x[key] for x in runs)

    return {
        "plugcharger_steps_per_s": round(med(refs, "steps_per_s"), 1),
        "tactile_plugin_steps_per_s": round(med(tacs, "steps_per_s"), 1),
        "ratio": round(
            statistics.median(
                t["steps_per_s"] / r["steps_per_s"] for r, t in zip(refs, tacs, strict=True)
            ),
            3,
        ),
        "sensor_us_per_step": round(med(tacs, "sensor_us_per_step"), 1),
        "wrapper_us_per_step": round(med(tacs, "wrapper_us_per_step"), 1),
        "reset_us_per_step": round(med(tacs, "reset_us_per_step"), 1),
        "plugcharger_cpu_us_per_step": round(med(refs, "cpu_us"), 1),
        "tactile_plugin_cpu_us_per_step": round(med(tacs, "cpu_us"), 1),
        "cpu_ratio": round(
            statistics.median(r["cpu_us"] / t["cpu_us"] for r, t in zip(refs, tacs, strict=True)),
            3,
        ),
        "plugcharger_resets_per_1k": round(med(refs, "resets") * 1000 / steps, 1),
        "tactile_plugin_resets_per_1k": round(med(tacs, "resets") * 1000 / steps, 1),
        "repeats": repeats,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs")
    parser.add_argument("--steps", type=int, default=None, help="steps per state run")
    parser.add_argument("--camera-steps", type=int, default=None, help="steps per camera run")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--no-camera", action="store_true", help="skip the camera figures")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fast-step", action="store_true",
                        help="ManiSkillTactileEnv(fast_step=True): its own step path on "
                             "tensordict's internals (default: TorchRL's public one)")
    args = parser.parse_args(argv)
    steps = args.steps or (300 if args.quick else 2000)
    cam_steps = args.camera_steps or (15 if args.quick else 100)
    repeats = args.repeats or (3 if args.quick else 5)
    torch.set_num_threads(1)
    result = run("state", steps, repeats, args.seed, args.fast_step)
    print("state:", result, flush=True)
    if not args.no_camera:
        result["camera"] = run("rgb", cam_steps, max(1, repeats - 1), args.seed, args.fast_step)
        print("camera:", result["camera"], flush=True)
    from ttp_rl.train.precision import cpu_info

    result["machine"] = cpu_info()
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
