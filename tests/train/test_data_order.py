"""The resumable data order: deterministic, disjoint across ranks, exact on resume."""

import itertools

import pytest

from ttp_rl.train.data_order import ResumableBatchOrder


def _take(order, n):
    return list(itertools.islice(iter(order), n))


def test_deterministic_and_covers_an_epoch():
    a = _take(ResumableBatchOrder(num_samples=12, batch_size=4, seed=3), 3)
    b = _take(ResumableBatchOrder(num_samples=12, batch_size=4, seed=3), 3)
    assert a == b
    assert sorted(i for batch in a for i in batch) == list(range(12))
    assert a != _take(ResumableBatchOrder(num_samples=12, batch_size=4, seed=4), 3)


@pytest.mark.parametrize("start", [0, 1, 2, 5, 7])
def test_resume_matches_uninterrupted(start):
    full = _take(ResumableBatchOrder(num_samples=10, batch_size=3, seed=0), 10)
    resumed = _take(ResumableBatchOrder(num_samples=10, batch_size=3, seed=0, start_batch=start), 10 - start)
    assert resumed == full[start:]


def test_ranks_are_disjoint_within_an_epoch():
    ranks = [
        _take(ResumableBatchOrder(num_samples=16, batch_size=2, seed=1, rank=r, world_size=2), 4)
        for r in range(2)
    ]
    seen = [set(i for batch in rk for i in batch) for rk in ranks]
    assert not seen[0] & seen[1]
    assert len(seen[0] | seen[1]) == 16


def test_too_small_dataset_is_an_error():
    with pytest.raises(ValueError, match="fewer than one global batch"):
        ResumableBatchOrder(num_samples=3, batch_size=2, seed=0, world_size=2)
