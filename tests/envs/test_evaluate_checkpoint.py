"""``python -m ttp_rl.envs.evaluate TASK --policy <checkpoint>``: a post-training checkpoint (a
tiny untrained TTP policy saved in the format recipes/posttrain.py writes) evaluated from the
checkpoint alone, reproducibly and with that policy; and the bad input."""

import dataclasses
import json

import pytest
import torch

from ttp_rl import keys

pytestmark = pytest.mark.sim

TASK = "SoftHard"
STEPS = 12  # episode length stored with the checkpoint (a short, fast episode)


def _save_tiny_checkpoint(run_dir, *, action_scale: float = 0.01, seed: int = 0,
                          tactile: bool = True, task: str = TASK):
    """A tiny TTP policy with identity-state / scaled-action normalisers, saved as
    recipes/posttrain.py's final checkpoint (``<run_dir>/checkpoints/step_<N>/``)."""
    from ttp_rl.envs.checkpoint_policy import ACTOR_STATE_KEY, actor_state, normalizer_tensors
    from ttp_rl.envs.tasks import get_task
    from ttp_rl.modules import get_config, make_ttp_policy
    from ttp_rl.spaces import EMBODIMENTS, Normalizer
    from ttp_rl.spaces.action import slot
    from ttp_rl.spaces.embodiments import embodiment_id, get_embodiment
    from ttp_rl.train.checkpoint import save_checkpoint

    spec = get_task(task)
    config = get_config("tiny", width=32, expert_width=16, depth=1, heads=2, image_size=32,
                        patch_size=8, max_text_len=64, num_denoise_steps=2, chunk=8, history=2,
                        mpg=tactile, tactile_expert=tactile)
    torch.manual_seed(seed)
    policy = make_ttp_policy(config)
    emb = embodiment_id(spec.embodiment)
    state_norm = Normalizer(num_embodiments=len(EMBODIMENTS), dim=keys.ACTION_DIM)
    state_norm.fitted[emb] = True  # identity: no dim normalised
    action_norm = Normalizer(num_embodiments=len(EMBODIMENTS), dim=keys.ACTION_DIM)
    action_norm.fitted[emb] = True
    action_norm.mask[emb] = get_embodiment(spec.embodiment).state_mask()
    action_norm.scale[emb] = action_scale  # small offsets from the current pose
    action_norm.offset[emb, slot("dexhand_position")] = -0.3  # the hand half closed
    dims = torch.zeros(keys.ACTION_DIM, dtype=torch.bool)
    dims[slot("eef_position")] = dims[slot("eef_rotation")] = True
    env_kwargs = {"obs_mode": "rgb", "history_length": config.history, "history_stride": 2,
                  "max_episode_steps": STEPS, "image_every": 4,
                  "env_kwargs": {"sensor_configs": {"width": 32, "height": 32}}}
    actor = actor_state(task=spec.name, embodiment=spec.embodiment, tactile=tactile,
                        replan_interval=4, delta_dims=dims, env_kwargs=env_kwargs)
    state = {"extra_state": {"ttp_config": dataclasses.asdict(config), ACTOR_STATE_KEY: actor}}
    return save_checkpoint(run_dir / "checkpoints", step=3, model_state=policy.state_dict(),
                           extra_tensors=normalizer_tensors(state_normalizer=state_norm,
                                                            action_normalizer=action_norm),
                           state=state, include_rng=False)


def _last_json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_a_checkpoint_is_evaluated_reproducibly_with_its_own_policy(tmp_path, capsys):
    from ttp_rl.envs.checkpoint_policy import load_checkpoint_policy
    from ttp_rl.envs.evaluate import evaluate_policy, main

    step_dir = _save_tiny_checkpoint(tmp_path / "run")
    argv = [TASK, "--policy", str(tmp_path / "run"), "--episodes", "2", "--split", "id"]
    report = main(argv)
    last = _last_json(capsys)
    assert last["task"] == TASK and last["policy"] == str(tmp_path / "run")
    assert last["episodes"] == 2 and last["seed"] == 0
    assert last["checkpoint"] == {"path": str(step_dir), "step": 3, "tactile": True,
                                  "replan_interval": 4}
    split = last["splits"]["id"]
    assert split["env_id"] == "SoftHard-v1" and "per_episode" not in split
    assert split["success_rate"]["n"] == 2
    assert 0.0 <= split["success_rate"]["low"] <= split["success_rate"]["high"] <= 1.0
    assert set(split["metrics"]) <= {"object_to_bin_dist", "peak_press_force", "stiffness"}
    rows = report["splits"]["id"]["per_episode"]
    assert [r["steps"] for r in rows] == [STEPS, STEPS]  # the checkpoint's episode length

    # the same checkpoint and seed, the step folder given this time: the same episodes
    assert main([*argv[:2], str(step_dir / "model.safetensors"), *argv[3:]])["splits"] == \
        report["splits"]
    capsys.readouterr()

    # the loaded policy called directly, in its own env, with the seed: the same episodes
    ck = load_checkpoint_policy(step_dir)
    assert ck.task == TASK and ck.tactile and ck.config.history == 2

    def make():
        torch.manual_seed(0)
        return ck.make_actor(autocast_dtype=_cli_autocast())

    seen = []
    direct = evaluate_policy(make, splits={"id": "SoftHard-v1"}, episodes=2, seed=0,
                             metrics=ck_metrics(), env_kwargs=ck.env_kwargs,
                             on_batch=lambda split, batch: seen.append(batch))
    assert direct["splits"]["id"]["per_episode"] == rows
    images = seen[0].get(keys.IMAGE_KEY)  # [T, V, 3, 32, 32]: RGB at the model's image size
    assert images.shape[-2:] == (32, 32)
    history = seen[0].get(keys.TACTILE_HISTORY_KEY)
    assert history.shape[1] == 2  # [T, L=2, hands, 351]

    # another policy (its actions 100x larger): other actions, clipped by the controller
    assert [r["action_clip_count"] for r in rows] == [0, 0]
    other = _save_tiny_checkpoint(tmp_path / "big", action_scale=1.0)
    big = main([TASK, "--policy", str(other), "--episodes", "2", "--split", "id"])
    assert all(r["action_clip_count"] > 0 for r in big["splits"]["id"]["per_episode"])


def ck_metrics():
    from ttp_rl.envs.tasks import get_task

    return get_task(TASK).metrics


def _cli_autocast():
    from ttp_rl.train.precision import resolve_precision

    return resolve_precision("auto", device="cpu").dtype


def test_a_tactile_blind_checkpoint_sees_no_touch(tmp_path):
    from ttp_rl.envs.actor import EnvActor
    from ttp_rl.envs.checkpoint_policy import load_checkpoint_policy

    ck = load_checkpoint_policy(_save_tiny_checkpoint(tmp_path, tactile=False))
    assert not ck.tactile and not ck.config.tactile_expert
    actor = ck.make_actor()
    inner = [m for m in actor.modules() if isinstance(m, EnvActor)]
    assert len(inner) == 1 and inner[0].tactile is False  # mask_tactile on its input


def test_bad_policy_arguments(tmp_path, capsys):
    from ttp_rl.envs.checkpoint_policy import load_checkpoint_policy
    from ttp_rl.envs.evaluate import main
    from ttp_rl.train.checkpoint import CheckpointError, save_checkpoint

    # neither a name nor a path
    missing = tmp_path / "nowhere"
    with pytest.raises(SystemExit):
        main([TASK, "--policy", str(missing), "--episodes", "1"])
    err = capsys.readouterr().err
    assert str(missing) in err and "expert, expert_blind, random" in err
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_checkpoint_policy(missing)

    # a checkpoint without the policy's metadata (e.g. a pre-training one)
    bare = save_checkpoint(tmp_path / "bare" / "checkpoints", step=1, model_state={},
                           state={"extra_state": {"ttp_config": {}}}, include_rng=False)
    with pytest.raises(CheckpointError, match=r"state\.json: no 'extra_state\.env_actor'"):
        load_checkpoint_policy(tmp_path / "bare")
    with pytest.raises(SystemExit):
        main([TASK, "--policy", str(tmp_path / "bare"), "--episodes", "1"])
    err = capsys.readouterr().err
    assert str(bare / "state.json") in err and "extra_state.env_actor" in err

    # the normalisers missing from the tensors
    no_norm = _save_tiny_checkpoint(tmp_path / "no_norm")
    from safetensors.torch import save_file

    save_file({}, str(no_norm / "extra.safetensors"))
    with pytest.raises(CheckpointError, match=r"extra\.safetensors: no tensors "
                                              r"\['normalizer\.state\.offset'"):
        load_checkpoint_policy(no_norm)

    # a folder that is no checkpoint
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="no state.json"):
        load_checkpoint_policy(tmp_path / "empty")

    # a checkpoint of another task (another embodiment)
    plug = _save_tiny_checkpoint(tmp_path / "plug", task="PlugIn")
    with pytest.raises(SystemExit):
        main([TASK, "--policy", str(plug), "--episodes", "1"])
    err = capsys.readouterr().err
    assert "'PlugIn' (embodiment 'franka_gripper')" in err
    assert "'SoftHard' (embodiment 'franka_inspire')" in err
    from ttp_rl.envs.evaluate import evaluate_task

    with pytest.raises(ValueError, match="post-trained on task 'PlugIn'.*not on task 'SoftHard'"):
        evaluate_task(TASK, policy=str(plug), episodes=1)
