"""Dataset statistics: mean tactile per taxel over available frames, prefix counts, the figure."""

from collections import Counter

import numpy as np
import pytest

from ttp_rl.data import lerobot_format as lf
from ttp_rl.data.stats import (
    compute_dataset_stats,
    instruction_prefix,
    main,
    plot_dataset_stats,
    region_means,
)
from ttp_rl.data.writer import LeRobotWriter


def _episode(t: int, right_value: float, left_available: bool) -> dict:
    frames = {
        lf.STATE: np.zeros((t, 200), np.float32),
        lf.STATE_MASK: np.ones((t, 200), bool),
        lf.ACTION: np.zeros((t, 200), np.float32),
        lf.ACTION_MASK: np.ones((t, 200), bool),
        lf.TACTILE_LEFT: np.full((t, 351), 0.9, np.float32),
        lf.TACTILE_RIGHT: np.zeros((t, 351), np.float32),
        lf.TACTILE_AVAILABLE: np.tile([left_available, True], (t, 1)),
    }
    frames[lf.TACTILE_RIGHT][:, :20] = right_value  # the first taxels (thumb proximal)
    return frames


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("stats") / "ds"
    writer = LeRobotWriter(root, fps=10, features=lf.tactile_features(cameras={}),
                           embodiment="human_mano")  # fmt: skip
    writer.add_episode(_episode(4, 1.0, False), task="Grasp the red box")
    writer.add_episode(_episode(6, 0.5, False), task="grasp the cup.")
    writer.add_episode(_episode(2, 0.0, True), task="Lift the ball")
    writer.finalize()
    return root


def test_statistics(dataset):
    stats = compute_dataset_stats(dataset)
    assert stats.num_episodes == 3 and stats.num_frames == 12
    assert stats.available_frames.tolist() == [2, 12]
    # left: only the 2 available frames count (their value 0.9); unavailable frames are ignored
    assert np.allclose(stats.mean_tactile[0], 0.9)
    right = stats.mean_tactile[1]
    assert np.isclose(right[0], (4 * 1.0 + 6 * 0.5) / 12) and np.allclose(right[20:], 0.0)
    assert stats.prefix_counts == Counter({"grasp": 2, "lift": 1})
    assert compute_dataset_stats(dataset, prefix_words=2).prefix_counts["grasp the"] == 2


def test_region_means_group_the_taxels_by_finger_and_palm(dataset):
    from ttp_rl.spaces.taxels import load_taxel_layout

    means = region_means(compute_dataset_stats(dataset))
    assert means["left"]["palm"] == pytest.approx(0.9) and means["left"]["fingertips"] == pytest.approx(0.9)
    names = np.array(load_taxel_layout(side="right").region_names)[
        load_taxel_layout(side="right").taxel_region.numpy()]
    first = names[:20]  # the taxels the fixture presses (the first 20)
    thumb = np.char.startswith(names, "thumb")
    expected = np.char.startswith(first, "thumb").sum() * (4 * 1.0 + 6 * 0.5) / 12 / thumb.sum()
    assert means["right"]["thumb"] == pytest.approx(expected)
    assert means["right"]["palm"] == 0.0 and means["right"]["little"] == 0.0


def test_instruction_prefix():
    assert instruction_prefix("  Push the ball forward") == "push"
    assert instruction_prefix("Stack, then pour", words=1) == "stack"
    with pytest.raises(ValueError, match="empty instruction"):
        instruction_prefix("   ")


def test_plot_and_cli(dataset, tmp_path):
    import matplotlib.image as mpimg

    out = plot_dataset_stats(compute_dataset_stats(dataset), tmp_path / "fig.png")
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 600
    assert img[..., :3].std() > 0.05  # not a blank canvas
    assert main([str(dataset), "--out", str(tmp_path / "cli.png")]) == 0
    assert (tmp_path / "cli.png").stat().st_size > 10_000


def test_cli_prints_the_region_means_last(dataset, tmp_path, capsys):
    import json

    main([str(dataset), "--out", str(tmp_path / "cli.png")])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 3 and summary["available_frames"] == {"left": 2, "right": 12}
    assert summary["mean_touch"]["left"]["palm"] == pytest.approx(0.9)
    assert summary["prefixes"] == {"grasp": 2, "lift": 1}
