"""Kill soak: long work killed with SIGKILL at random moments, resumed, and compared with an
uninterrupted run.

    python benchmarks/soak_kill.py                 # 24 pre-training kills, 4 + 4 data / demo kills
    python benchmarks/soak_kill.py --quick         # the CI version (tests/test_soak_kill.py)

Three kinds of work, each run once uninterrupted (the reference) and then in sequences of
launches, each launch killed at a moment drawn from a seeded generator, until one launch ends:

- **pre-training** (``recipes/pretrain_bc.py`` at a tiny config, ``resume=true``): killed during
  start-up, training steps, validation (timed from the run's progress lines) or inside a
  checkpoint write (a tensor file cut in half, before / after the staged directory's rename,
  before the ``latest`` pointer moves, in the middle of pruning an old checkpoint: points
  :mod:`_soak_child` hits from inside). After every kill every ``step_*`` checkpoint and the
  ``latest`` pointer must load; at the end the final weights, optimiser state, extra tensors
  (normaliser, RNG), scheduler, stored validation metrics and ``metrics.json`` must equal the
  reference bit for bit.
- **the embedded dataset's generation** (:func:`ttp_rl.data.synthetic.ensure_default_dataset` at
  a small size, with its frame cache): after every kill the final folder is absent or complete;
  at the end every file equals the reference's.
- **demo collection** (:func:`ttp_rl.envs.demo_cache.ensure_demos`, PlugIn, state observations):
  the same.

The last line is one JSON object: kills by phase, resumes, corrupt artefacts found, debris left,
and whether everything equals the uninterrupted result.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHILD = ROOT / "benchmarks" / "_soak_child.py"
TINY = ["model.width=96", "model.expert_width=96", "model.depth=2", "train.batch_size=4",
        "eval.batches=2", "eval.batch_size=4", "eval.num_samples=2", "train.log_every=1",
        "data.chunk=8", "data.history=2", "data.stride=2", "train.compile=false",
        "train.time_budget_s=null", "threads=1", "deterministic=true"]
CHECKPOINT_POINTS = ["save_file.1", "save_file.2", "save_file.3", "publish.before",
                     "publish.after", "latest", "prune"]


def _env(**extra) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE", MUJOCO_GL="egl",
               TTP_RL_PROGRESS="log", TTP_RL_PROGRESS_INTERVAL_S="0.5", **extra)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Launch:
    """One child process; its output lines with arrival times, read by a thread."""

    def __init__(self, args: list[str], *, env: dict) -> None:
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, str(CHILD), *args], cwd=ROOT, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.monotonic() - self.t0, line.rstrip()))

    def wait_line(self, text: str, timeout: float) -> float | None:
        """Seconds since launch when a line containing ``text`` arrived (None: it ended first)."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            for t, line in self.lines[seen:]:
                if text in line:
                    return t
            seen = len(self.lines)
            if self.proc.poll() is not None:
                self._reader.join(5)
                return next((t for t, line in self.lines if text in line), None)
            time.sleep(0.02)
        raise TimeoutError(f"no line with {text!r} within {timeout} s")

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)

    def finish(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        self._reader.join(5)
        return rc

    def phase(self) -> str:
        """What the process was doing, from its last progress line."""
        for _, line in reversed(self.lines):
            for marker, name in (("validation at step", "validation"), ("train:", "train"),
                                 ("saved checkpoint", "train"), ("frame cache", "frame cache"),
                                 ("synthetic episodes", "generation"),
                                 ("collecting", "collection")):
                if marker in line:
                    return name
        return "start-up"

    def tail(self, n: int = 30) -> str:
        return "\n".join(line for _, line in self.lines[-n:])


# -- checks ---------------------------------------------------------------------------------
def checkpoint_problems(run_dir: Path) -> tuple[list[str], int]:
    """(corrupt artefacts under trusted names, debris entries) of a run directory."""
    from ttp_rl.train.checkpoint import load_checkpoint

    root = run_dir / "checkpoints"
    problems, debris = [], 0
    if root.is_dir():
        for p in sorted(root.iterdir()):
            if p.name.startswith("."):
                debris += 1
            elif p.name.startswith("step_"):
                try:
                    load_checkpoint(p)
                except Exception as e:  # noqa: BLE001 - any failure is a corrupt checkpoint
                    problems.append(f"{p}: {type(e).__name__}: {e}")
        if (root / "latest").exists():
            try:
                load_checkpoint(root)
            except Exception as e:  # noqa: BLE001
                problems.append(f"{root}/latest: {type(e).__name__}: {e}")
    metrics = run_dir / "metrics.json"
    if metrics.exists():
        try:
            json.loads(metrics.read_text())
        except json.JSONDecodeError as e:
            problems.append(f"{metrics}: {e}")
    return problems, debris


def compare_runs(ref: Path, run: Path) -> list[str]:
    """Differences between two finished pre-training runs (empty: bit-equal)."""
    import torch
    from safetensors.torch import load_file

    diffs = []
    final = json.loads((ref / "metrics.json").read_text())["steps"]
    a_dir = ref / "checkpoints" / f"step_{final:08d}"
    b_dir = run / "checkpoints" / f"step_{final:08d}"
    for name in ("model", "optimizer", "extra"):
        a, b = (load_file(str(d / f"{name}.safetensors")) for d in (a_dir, b_dir))
        if a.keys() != b.keys():
            diffs.append(f"{name}: keys differ")
        diffs += [f"{name}.{k}" for k in a if k in b and not torch.equal(a[k], b[k])]
    sa, sb = (json.loads((d / "state.json").read_text()) for d in (a_dir, b_dir))
    for meta in (sa, sb):  # the run directory is the one field that must differ
        meta["state"]["extra_state"]["config"].pop("run_dir", None)
        meta["state"]["extra_state"]["config"].pop("resume", None)
    diffs += [f"state.json: {k}" for k in sa if sa[k] != sb.get(k)]
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (ref, run))
    diffs += [f"metrics.json: {k}" for k in ("initial", "final", "steps", "checks")
              if ma[k] != mb[k]]
    return diffs


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``. A frame cache is named by a key of the dataset's
    path and its JSON names that path: its folder name and JSON are left out, its arrays not."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if not p.is_file():
            continue
        if ".ttp_rl_cache" in rel.parts:
            if rel.suffix == ".json":
                continue
            parts = list(rel.parts)
            parts[parts.index(".ttp_rl_cache") + 1] = "<key>"
            rel = Path(*parts)
        out[str(rel)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


# -- the soaks ------------------------------------------------------------------------------
def soak_pretrain(work: Path, *, kills: int, per_sequence: int, rng: random.Random,
                  steps: int, timeout: float) -> dict:
    from ttp_rl.data.synthetic import generate_dataset

    data = generate_dataset(work / "data", episodes=5, seed=3, workers=1)
    common = [f"data.path={data}", f"train.steps={steps}", "train.checkpoint_every=2",
              "train.eval_every=4", *TINY]
    ref = work / "reference"
    t = time.monotonic()
    first = Launch(["pretrain", *common, f"run_dir={ref}"], env=_env())
    if first.finish(timeout) != 0:
        raise RuntimeError(f"the uninterrupted run failed:\n{first.tail()}")
    ref_s = time.monotonic() - t
    t_train = next(t for t, line in first.lines if "train: started" in line)
    out = {"kills": 0, "by_phase": {}, "by_point": {}, "launches": 1, "resumes": 0,
           "sequences": 0, "corrupt_artefacts": [], "debris_max": 0, "unequal": [],
           "crashes": [], "reference_s": round(ref_s, 1)}
    while out["kills"] < kills:
        out["sequences"] += 1
        run_dir = work / f"run{out['sequences']}"
        in_seq = 0
        while True:
            plan = None
            if in_seq < per_sequence and out["kills"] < kills:
                plan = rng.choice(["start-up", "train", "validation", "checkpoint"])
            env = _env()
            if plan == "checkpoint":
                point = rng.choice(CHECKPOINT_POINTS)
                env["SOAK_KILL_AT"] = f"{point}:{rng.randint(1, 2)}"
            launch = Launch(["pretrain", *common, f"run_dir={run_dir}", "resume=true"], env=env)
            out["launches"] += 1
            out["resumes"] += (run_dir / "checkpoints" / "latest").exists()
            if plan == "start-up":
                time.sleep(rng.uniform(0.3, t_train))
            elif plan == "train":
                if launch.wait_line("train: started", timeout) is not None:
                    time.sleep(rng.uniform(0.0, 1.5))
            elif plan == "validation":
                if launch.wait_line("validation at step", timeout) is not None:
                    time.sleep(rng.uniform(0.0, 0.5))
            phase = launch.phase() if plan != "checkpoint" else "checkpoint write"
            if plan not in (None, "checkpoint"):
                launch.kill()
            rc = launch.finish(timeout)
            if rc == -signal.SIGKILL:
                in_seq += 1
                out["kills"] += 1
                out["by_phase"][phase] = out["by_phase"].get(phase, 0) + 1
                if plan == "checkpoint":
                    key = env["SOAK_KILL_AT"].split(":")[0]
                    out["by_point"][key] = out["by_point"].get(key, 0) + 1
                problems, debris = checkpoint_problems(run_dir)
                out["corrupt_artefacts"] += problems
                out["debris_max"] = max(out["debris_max"], debris)
                if (run_dir / "metrics.json").exists():  # killed after it finished: the end
                    break
                continue
            if rc != 0:
                out["crashes"].append(f"sequence {out['sequences']}: exit {rc}\n{launch.tail()}")
            break
        if (run_dir / "metrics.json").exists():
            out["unequal"] += [f"sequence {out['sequences']}: {d}"
                               for d in compare_runs(ref, run_dir)]
        else:
            out["unequal"].append(f"sequence {out['sequences']}: no metrics.json")
    out["bit_equal"] = not out["unequal"] and not out["crashes"]
    return out


def soak_folder(work: Path, *, kind: str, args: list[str], final: str, marker: str, kills: int,
                per_sequence: int, rng: random.Random, timeout: float) -> dict:
    """Kills of a job that builds one folder ``<cache>/<final>`` (a glob): the embedded
    dataset's generation with its frame cache, demo collection. Each sequence starts from an
    empty cache and is killed until ``per_sequence`` kills are in or a launch ends by itself:
    during start-up, or after the progress line ``marker`` that starts the work."""
    from ttp_rl.data.check import check_dataset

    ref_cache = work / "reference"
    t = time.monotonic()
    first = Launch([kind, str(ref_cache), *args], env=_env())
    if first.finish(timeout) != 0:
        raise RuntimeError(f"the uninterrupted {kind} run failed:\n{first.tail()}")
    ref_s = time.monotonic() - t
    t_work = next(t for t, line in first.lines if marker in line)
    (reference,) = ref_cache.glob(final)
    reference = tree_digest(reference)
    out = {"kills": 0, "by_phase": {}, "launches": 1, "sequences": 0, "corrupt_artefacts": [],
           "debris_max": 0, "unequal": [], "reference_s": round(ref_s, 1)}
    while out["kills"] < kills:
        out["sequences"] += 1
        cache, in_seq = work / f"run{out['sequences']}", 0
        while True:
            launch = Launch([kind, str(cache), *args], env=_env())
            out["launches"] += 1
            killing = in_seq < per_sequence and out["kills"] < kills
            if killing:
                if rng.random() < 0.25:
                    time.sleep(rng.uniform(0.3, t_work))
                elif launch.wait_line(marker, timeout) is not None:
                    time.sleep(rng.uniform(0.0, 0.9 * (ref_s - t_work)))
                phase = launch.phase()
                launch.kill()
            rc = launch.finish(timeout)
            done = sorted(cache.glob(final))
            if killing and rc == -signal.SIGKILL:
                in_seq += 1
                out["kills"] += 1
                out["by_phase"][phase] = out["by_phase"].get(phase, 0) + 1
                for folder in done:  # under the final name: must be whole
                    out["corrupt_artefacts"] += [str(p) for p in check_dataset(folder)]
                if cache.is_dir():
                    out["debris_max"] = max(out["debris_max"],
                                            sum(p.name.startswith(".") for p in cache.iterdir()))
                continue
            if rc != 0:
                raise RuntimeError(f"{kind}: a launch failed ({rc}):\n{launch.tail()}")
            break
        if len(done) != 1 or tree_digest(done[0]) != reference:
            out["unequal"].append(f"sequence {out['sequences']}: {[str(d) for d in done]}")
    out["equal"] = not out["unequal"]
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a few kills of each (the CI version)")
    p.add_argument("--kills", type=int, default=None, help="pre-training kills (default 24)")
    p.add_argument("--data-kills", type=int, default=None, help="kills of data generation "
                   "and of demo collection, each (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-demos", action="store_true", help="skip demo collection (no SAPIEN)")
    p.add_argument("--workdir", default=None, help="keep the runs here (default: a temp dir)")
    args = p.parse_args(argv)
    kills = args.kills if args.kills is not None else (3 if args.quick else 24)
    data_kills = args.data_kills if args.data_kills is not None else (1 if args.quick else 4)
    rng = random.Random(args.seed)
    work = Path(args.workdir or tempfile.mkdtemp(prefix="ttp_rl_soak_kill_"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    result = {"seed": args.seed}
    try:
        result["pretrain"] = soak_pretrain(work / "pretrain", kills=kills, rng=rng,
                                           per_sequence=3 if args.quick else 6, steps=12,
                                           timeout=600)
        result["dataset"] = soak_folder(work / "dataset", kind="dataset", args=["8"],
                                        final="default-v*", marker="synthetic episodes: started",
                                        kills=data_kills, rng=rng,
                                        per_sequence=2, timeout=600)
        if not args.no_demos:
            result["demos"] = soak_folder(work / "demos", kind="demos",
                                          args=["PlugIn", "2", "0"],
                                          final="TactilePlugIn-v1-seed0-n2-*",
                                          marker="collecting TactilePlugIn-v1", kills=data_kills,
                                          per_sequence=2, rng=rng, timeout=600)
    finally:
        if args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    parts = [v for k, v in result.items() if isinstance(v, dict)]
    result["kills"] = sum(v["kills"] for v in parts)
    result["corrupt_artefacts"] = sum(len(v["corrupt_artefacts"]) for v in parts)
    result["all_equal"] = (result["pretrain"]["bit_equal"]
                           and all(v["equal"] for k, v in result.items()
                                   if k in ("dataset", "demos")))
    result["seconds"] = round(time.monotonic() - t0, 1)
    from ttp_rl.train.precision import cpu_info

    result["machine"] = cpu_info()
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
