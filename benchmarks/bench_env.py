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

The tasks of ``--tasks`` (default ``SoftHard``; ``all``: every registered task but the PlugIn
ones): each through ManiSkillTactileEnv with its sensors vs the same ManiSkill task built with
``tactile=False`` (the same robot and scene, no sensors) through its gymnasium API, both
replaying the task's scripted expert's controller actions (recorded once, with touch: the hand
meets the objects as the task intends, and both envs simulate the same contacts), 200-step
episodes, the scene rebuilt at every reset in both.

ManiSkillTactileEnv runs TorchRL's public step path unless ``--fast-step``
(``ManiSkillTactileEnv(fast_step=True)``: its own step path on tensordict's internals).

The LAST line printed is one JSON object:
``{"plugcharger_steps_per_s", "tactile_plugin_steps_per_s", "ratio", "sensor_us_per_step",
"wrapper_us_per_step", "reset_us_per_step", "cpu_ratio", "plugcharger_resets_per_1k",
"tactile_plugin_resets_per_1k", "repeats", "tasks": {name: {"env_id", "maniskill_steps_per_s",
"tactile_steps_per_s", "ratio", "sensor_us_per_step", "cpu_ratio", "resets_per_1k", "repeats"}},
"camera": {the PlugIn figures for obs_mode="rgb"}, "machine"}``.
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


def bench_gym(env, actions: list[torch.Tensor], seed: int) -> dict:
    """A ManiSkill env through its gymnasium API: ``env.step`` over ``actions``, auto-reset."""
    env.reset(seed=seed)
    resets = 0
    t, c = time.perf_counter(), time.thread_time()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if bool(term.any() or trunc.any()):
            env.reset()
            resets += 1
    cpu, wall = time.thread_time() - c, time.perf_counter() - t
    steps = len(actions)
    return {"steps_per_s": steps / wall, "cpu_us": cpu / steps * 1e6, "resets": resets}


def bench_plugcharger(env, steps: int, seed: int) -> dict:
    return bench_gym(env, _actions(env.unwrapped.single_action_space, steps, seed), seed)


def _paired(refs: list[dict], tacs: list[dict]) -> tuple[float, float]:
    """Medians over the repeats of the throughput ratio (ours / reference, wall clock) and of
    the CPU-time ratio (reference / ours), each from neighbouring runs."""
    pairs = list(zip(refs, tacs, strict=True))
    return (round(statistics.median(t["steps_per_s"] / r["steps_per_s"] for r, t in pairs), 3),
            round(statistics.median(r["cpu_us"] / t["cpu_us"] for r, t in pairs), 3))


def _alternate(bench_ref, bench_ours, steps: int, repeats: int, seed: int):
    """A short warm-up of each (first steps allocate), then ``repeats`` runs alternating between
    the reference and ours, run ``r`` with seed ``seed + r``: ``(ref runs, our runs)``."""
    bench_ref(min(steps, 20), seed)
    bench_ours(min(steps, 20), seed)
    refs, tacs = [], []
    for r in range(repeats):
        refs.append(bench_ref(steps, seed + r))
        tacs.append(bench_ours(steps, seed + r))
    return refs, tacs


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(x[key] for x in runs)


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


def expert_actions(env_id: str, steps: int, seed: int) -> list[torch.Tensor]:
    """``steps`` controller actions of the task's scripted expert (with its touch), recorded at
    ManiSkill's ``_step_action`` while it runs through ManiSkillTactileEnv, episode after
    episode: a stream that makes the hand meet the task's objects as the task intends."""
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.envs.transforms import make_tactile_env

    spec = get_task(env_id)
    env = make_tactile_env(env_id, history_length=0, max_episode_steps=EPISODE_STEPS)
    expert = spec.make_expert(seed=seed, embodiment=spec.embodiment)
    ms, recorded = env.base_env.ms_env, []
    step_action = ms._step_action

    def record(action):
        if action is not None:
            recorded.append(torch.as_tensor(action).reshape(-1).clone())
        return step_action(action)

    ms._step_action = record
    try:
        env.set_seed(seed)
        td = env.reset()
        while len(recorded) < steps:
            _, td = env.step_and_maybe_reset(expert(td))
    finally:
        env.close()
    return recorded[:steps]


def run_task(env_id: str, steps: int, repeats: int, seed: int, fast_step: bool = False) -> dict:
    """A tactile task through ManiSkillTactileEnv (its sensors on) vs the same ManiSkill task
    with ``tactile=False`` (the same robot and scene, no sensors) through its gymnasium API, in
    one process, both replaying the scripted expert's controller actions
    (:func:`expert_actions`), 200-step episodes, the scene rebuilt at every reset in both."""
    import gymnasium as gym

    from ttp_rl import keys
    from ttp_rl.envs import ManiSkillTactileEnv
    from ttp_rl.envs.tasks import get_task, task_module

    spec = get_task(env_id)
    task_module(env_id)
    actions = expert_actions(env_id, steps, seed)
    common = dict(num_envs=1, sim_backend="physx_cpu", render_backend="cpu",
                  control_mode=spec.control_mode, reward_mode="sparse")
    ref = gym.make(env_id, obs_mode="state", max_episode_steps=EPISODE_STEPS,
                   tactile=False, **common)
    ours = ManiSkillTactileEnv(env_id, control_mode=spec.control_mode,
                               max_episode_steps=EPISODE_STEPS, fast_step=fast_step)

    def bench_ours(steps: int, seed: int) -> dict:
        ours.set_seed(seed)
        td = ours.reset()
        ms = ours.ms_env
        capture = _Group([(ms.tactile_sensors, "capture")])
        projector = _Group([(proj, "forward") for proj in ours.projectors.values()])
        resets = 0
        t, c = time.perf_counter(), time.thread_time()
        for a in actions[:steps]:
            td.set(keys.ACTION_KEY, a)
            out, td = ours.step_and_maybe_reset(td)
            resets += bool(out.get(("next", "done")))
        cpu, total = time.thread_time() - c, time.perf_counter() - t
        projector.restore()
        capture.restore()
        return {"steps_per_s": steps / total, "cpu_us": cpu / steps * 1e6, "resets": resets,
                "sensor_us_per_step": (capture.total + projector.total) / steps * 1e6}

    refs, tacs = _alternate(lambda n, sd: bench_gym(ref, actions[:n], sd), bench_ours,
                            steps, repeats, seed)
    ref.close()
    ours.close()
    ratio, cpu_ratio = _paired(refs, tacs)
    return {
        "env_id": env_id,
        "maniskill_steps_per_s": round(_median(refs, "steps_per_s"), 1),
        "tactile_steps_per_s": round(_median(tacs, "steps_per_s"), 1),
        "ratio": ratio,
        "sensor_us_per_step": round(_median(tacs, "sensor_us_per_step"), 1),
        "cpu_ratio": cpu_ratio,
        "resets_per_1k": round(_median(tacs, "resets") * 1000 / steps, 1),
        "repeats": repeats,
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
    refs, tacs = _alternate(lambda n, sd: bench_plugcharger(ref, n, sd),
                            lambda n, sd: bench_tactile(ours, n, sd), steps, repeats, seed)
    ref.close()
    ours.close()

    ratio, cpu_ratio = _paired(refs, tacs)
    return {
        "plugcharger_steps_per_s": round(_median(refs, "steps_per_s"), 1),
        "tactile_plugin_steps_per_s": round(_median(tacs, "steps_per_s"), 1),
        "ratio": ratio,
        "sensor_us_per_step": round(_median(tacs, "sensor_us_per_step"), 1),
        "wrapper_us_per_step": round(_median(tacs, "wrapper_us_per_step"), 1),
        "reset_us_per_step": round(_median(tacs, "reset_us_per_step"), 1),
        "plugcharger_cpu_us_per_step": round(_median(refs, "cpu_us"), 1),
        "tactile_plugin_cpu_us_per_step": round(_median(tacs, "cpu_us"), 1),
        "cpu_ratio": cpu_ratio,
        "plugcharger_resets_per_1k": round(_median(refs, "resets") * 1000 / steps, 1),
        "tactile_plugin_resets_per_1k": round(_median(tacs, "resets") * 1000 / steps, 1),
        "repeats": repeats,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs")
    parser.add_argument("--steps", type=int, default=None, help="steps per state run")
    parser.add_argument("--camera-steps", type=int, default=None, help="steps per camera run")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--no-camera", action="store_true", help="skip the camera figures")
    parser.add_argument("--tasks", default="SoftHard",
                        help="comma-separated tasks measured against themselves without touch "
                             "('all': every registered task but PlugIn / PlugInAxial, which the "
                             "PlugCharger comparison covers; '': none)")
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
    from ttp_rl.envs.tasks import TASKS

    names = ([n for n in TASKS if n not in ("PlugIn", "PlugInAxial")] if args.tasks == "all"
             else [n for n in args.tasks.split(",") if n])
    result["tasks"] = {}
    for name in names:
        result["tasks"][name] = run_task(TASKS[name][1], steps, repeats, args.seed,
                                         args.fast_step)
        print(f"{name}:", result["tasks"][name], flush=True)
    if not args.no_camera:
        result["camera"] = run("rgb", cam_steps, max(1, repeats - 1), args.seed, args.fast_step)
        print("camera:", result["camera"], flush=True)
    from ttp_rl.train.precision import cpu_info

    result["machine"] = cpu_info()
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
