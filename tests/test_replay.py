"""Tests of cmpo.replay.ReplayBuffer: storage, ring wrap-around, flags, persistence, errors."""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from cmpo.replay import Batch, ReplayBuffer


def _transition(i: int) -> dict[str, object]:
    """A transition whose every field encodes its index ``i``."""
    return {
        "obs": np.full(3, i, dtype=np.float32),
        "action": np.full(2, -i, dtype=np.float32),
        "reward": float(i) / 10.0,
        "next_obs": np.full(3, i + 0.5, dtype=np.float32),
        "terminated": i % 3 == 0,
        "truncated": i % 3 == 1,
    }


def _batch_of(indices: range) -> dict[str, np.ndarray]:
    rows = [_transition(i) for i in indices]
    return {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}


def _all_rows(buf: ReplayBuffer) -> Batch:
    """Every stored row, read through ``sample`` with enough draws to see each row."""
    batch = buf.sample(4000, np.random.default_rng(0))
    return batch


def test_single_add_and_sample_returns_float32_tensors() -> None:
    buf = ReplayBuffer(10, obs_shape=(3,), action_shape=(2,))
    buf.add(**_transition(4))
    assert len(buf) == 1 and buf.total_added == 1
    batch = buf.sample(5, np.random.default_rng(0))
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        tensor = getattr(batch, name)
        assert isinstance(tensor, torch.Tensor)
        assert tensor.dtype == torch.float32, name
    assert batch.obs.shape == (5, 3) and batch.action.shape == (5, 2)
    assert batch.reward.shape == (5,) and batch.terminated.shape == (5,)
    assert torch.all(batch.obs == 4.0) and torch.all(batch.action == -4.0)
    assert torch.allclose(batch.reward, torch.full((5,), 0.4))
    assert torch.all(batch.next_obs == 4.5)


def test_terminated_and_truncated_are_stored_separately() -> None:
    buf = ReplayBuffer(10, obs_shape=(3,), action_shape=(2,))
    # Index 3: terminated only; index 4: truncated only; index 5: neither.
    for i in (3, 4, 5):
        buf.add(**_transition(i))
    batch = _all_rows(buf)
    index = batch.obs[:, 0].long()
    assert set(index.tolist()) == {3, 4, 5}
    for i, term, trunc in ((3, 1.0, 0.0), (4, 0.0, 1.0), (5, 0.0, 0.0)):
        rows = index == i
        assert torch.all(batch.terminated[rows] == term)
        assert torch.all(batch.truncated[rows] == trunc)


def test_ring_buffer_overwrites_oldest_first() -> None:
    buf = ReplayBuffer(4, obs_shape=(3,), action_shape=(2,))
    for i in range(6):
        buf.add(**_transition(i))
    assert len(buf) == 4 and buf.total_added == 6
    assert buf.state_dict()["pos"] == 2
    stored = set(_all_rows(buf).obs[:, 0].long().tolist())
    assert stored == {2, 3, 4, 5}
    # Each row keeps its own fields together after the wrap.
    batch = _all_rows(buf)
    assert torch.allclose(batch.next_obs[:, 0], batch.obs[:, 0] + 0.5)
    assert torch.allclose(batch.action[:, 0], -batch.obs[:, 0])


def test_batch_add_equals_sequential_adds_across_the_wrap() -> None:
    seq = ReplayBuffer(5, obs_shape=(3,), action_shape=(2,))
    vec = ReplayBuffer(5, obs_shape=(3,), action_shape=(2,))
    for i in range(3):
        seq.add(**_transition(i))
    vec.add(**_batch_of(range(3)))
    for i in range(3, 7):  # wraps around the end of the ring
        seq.add(**_transition(i))
    vec.add(**_batch_of(range(3, 7)))
    assert seq.state_dict() == vec.state_dict()
    a = seq.sample(64, np.random.default_rng(1))
    b = vec.sample(64, np.random.default_rng(1))
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_batch_larger_than_capacity_keeps_the_newest() -> None:
    buf = ReplayBuffer(3, obs_shape=(3,), action_shape=(2,))
    buf.add(**_transition(100))
    buf.add(**_batch_of(range(7)))
    assert len(buf) == 3 and buf.total_added == 8
    assert set(_all_rows(buf).obs[:, 0].long().tolist()) == {4, 5, 6}
    # The write position continues as if the 7 rows had been added one at a time.
    seq = ReplayBuffer(3, obs_shape=(3,), action_shape=(2,))
    seq.add(**_transition(100))
    for i in range(7):
        seq.add(**_transition(i))
    assert seq.state_dict() == buf.state_dict()


def test_sampling_is_reproducible_and_uniform() -> None:
    buf = ReplayBuffer(8, obs_shape=(3,), action_shape=(2,))
    buf.add(**_batch_of(range(8)))
    a = buf.sample(32, np.random.default_rng(7))
    b = buf.sample(32, np.random.default_rng(7))
    assert torch.equal(a.obs, b.obs)
    counts = np.bincount(buf.sample(8000, np.random.default_rng(3)).obs[:, 0].long(), minlength=8)
    # 1000 expected per row; 5 standard deviations is about 150.
    assert np.all(np.abs(counts - 1000) < 150), counts


def test_save_load_round_trip(tmp_path: Path) -> None:
    buf = ReplayBuffer(5, obs_shape=(3,), action_shape=(2,))
    for i in range(7):
        buf.add(**_transition(i))
    path = tmp_path / "sub" / "buffer.npz"
    buf.save(path)
    assert path.exists()
    assert [p.name for p in path.parent.iterdir()] == ["buffer.npz"]  # no temp file left
    loaded = ReplayBuffer.load(path)
    assert loaded.state_dict() == buf.state_dict()
    a = buf.sample(50, np.random.default_rng(2))
    b = loaded.sample(50, np.random.default_rng(2))
    for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    # The loaded buffer continues the ring where the original left off.
    buf.add(**_transition(50))
    loaded.add(**_transition(50))
    assert torch.equal(
        buf.sample(50, np.random.default_rng(4)).obs,
        loaded.sample(50, np.random.default_rng(4)).obs,
    )


def test_save_of_partial_buffer_stores_only_filled_rows(tmp_path: Path) -> None:
    buf = ReplayBuffer(100_000, obs_shape=(3,), action_shape=(2,))
    buf.add(**_transition(1))
    buf.save(tmp_path / "b.npz")
    assert os.path.getsize(tmp_path / "b.npz") < 10_000
    assert len(ReplayBuffer.load(tmp_path / "b.npz")) == 1


def test_save_replaces_existing_file_atomically(tmp_path: Path) -> None:
    path = tmp_path / "b.npz"
    path.write_bytes(b"old contents")
    buf = ReplayBuffer(4, obs_shape=(3,), action_shape=(2,))
    buf.add(**_transition(2))
    buf.save(path)
    assert len(ReplayBuffer.load(path)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.npz"]


def test_load_rejects_foreign_files(tmp_path: Path) -> None:
    path = tmp_path / "x.npz"
    np.savez(path, a=np.zeros(3))
    with pytest.raises(ValueError, match="not a ReplayBuffer"):
        ReplayBuffer.load(path)


@pytest.mark.parametrize("capacity", [0, -3, 2.5, True])
def test_rejects_bad_capacity(capacity: object) -> None:
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(capacity, obs_shape=(3,), action_shape=(2,))  # type: ignore[arg-type]


def test_sampling_empty_buffer_raises() -> None:
    buf = ReplayBuffer(4, obs_shape=(3,), action_shape=(2,))
    with pytest.raises(ValueError, match="empty"):
        buf.sample(2, np.random.default_rng(0))


def test_sampling_non_positive_batch_raises() -> None:
    buf = ReplayBuffer(4, obs_shape=(3,), action_shape=(2,))
    buf.add(**_transition(0))
    with pytest.raises(ValueError, match="batch_size"):
        buf.sample(0, np.random.default_rng(0))


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("obs", np.zeros(4), "obs"),
        ("action", np.zeros(3), "action"),
        ("next_obs", np.zeros((1, 3)), "next_obs"),
        ("reward", np.zeros(2), "reward"),
        ("terminated", [True, False], "terminated"),
    ],
)
def test_add_rejects_wrong_shapes(field: str, value: object, message: str) -> None:
    buf = ReplayBuffer(4, obs_shape=(3,), action_shape=(2,))
    transition = _transition(1)
    transition[field] = value
    with pytest.raises(ValueError, match=message):
        buf.add(**transition)
    assert len(buf) == 0


def test_batch_add_rejects_mismatched_leading_axis() -> None:
    buf = ReplayBuffer(8, obs_shape=(3,), action_shape=(2,))
    batch = _batch_of(range(4))
    batch["reward"] = batch["reward"][:3]
    with pytest.raises(ValueError, match="reward"):
        buf.add(**batch)
    assert len(buf) == 0


def test_data_returns_the_stored_transitions_and_concat_batches() -> None:
    from cmpo.replay import concat_batches

    buf = ReplayBuffer(3, obs_shape=(2,), action_shape=(1,))
    for i in range(5):  # wraps: keeps transitions 2, 3, 4
        buf.add(np.full(2, i), np.full(1, i), float(i), np.full(2, i + 1), i == 4, False)
    data = buf.data()
    assert sorted(data["reward"].tolist()) == [2.0, 3.0, 4.0]
    assert data["obs"].shape == (3, 2) and data["terminated"].sum() == 1.0
    data["obs"][:] = -1  # a copy: the buffer is unchanged
    assert buf.data()["obs"].min() >= 2
    rng = np.random.default_rng(0)
    a, b = buf.sample(4, rng), buf.sample(2, rng)
    both = concat_batches(a, b)
    assert both.obs.shape == (6, 2)
    # every field is its own fields' concatenation (terminated is the critic's mask, Eq. 9)
    flags = ReplayBuffer(2, obs_shape=(2,), action_shape=(1,))
    flags.add(np.zeros(2), np.zeros(1), 0.0, np.ones(2), True, False)
    flags.add(np.ones(2), np.ones(1), 1.0, np.zeros(2), False, True)
    c = flags.sample(6, rng)
    assert c.terminated.tolist() != c.truncated.tolist()
    for parts in ((a, b), (a, c), (c, b, a)):
        joined = concat_batches(*parts)
        for name in ("obs", "action", "reward", "next_obs", "terminated", "truncated"):
            expected = torch.cat([getattr(x, name) for x in parts])
            assert torch.equal(getattr(joined, name), expected), name


def test_row_memo_recomputes_overwritten_rows_and_round_trips(tmp_path):
    from cmpo.replay_memo import RowMemo

    buf = ReplayBuffer(4, obs_shape=(1,), action_shape=(1,))

    def add(value):
        buf.add([value], [0.0], 0.0, [0.0], terminated=False, truncated=False)

    for v in (1.0, 2.0, 3.0):
        add(v)
    computed = []

    def obs_of(rows):
        computed.append(rows.tolist())
        return buf.gather(rows).obs

    memo = RowMemo(buf, width=1)
    assert memo.get(np.array([0, 1, 2]), obs_of).ravel().tolist() == [1.0, 2.0, 3.0]
    add(4.0)
    add(5.0)  # the ring overwrites row 0 (1.0 -> 5.0)
    assert memo.get(np.array([0, 1, 3]), obs_of).ravel().tolist() == [5.0, 2.0, 4.0]
    assert computed == [[0, 1, 2], [0, 3]]
    path = tmp_path / "memo.pt"
    torch.save(memo.state_dict(), path)
    other = RowMemo(buf, width=1)
    other.load_state_dict(torch.load(path, weights_only=True))
    assert other.get(np.array([3, 2, 1, 0]), obs_of).ravel().tolist() == [4.0, 3.0, 2.0, 5.0]
    assert len(computed) == 2  # everything came from the restored entries
    other.invalidate()
    other.get(np.array([1]), obs_of)
    assert computed[-1] == [1]
    with pytest.raises(ValueError, match="expected at most 4 rows"):
        RowMemo(buf, width=1).load_state_dict(
            {"values": torch.zeros(5, 1), "serials": torch.zeros(5, dtype=torch.int64)}
        )
    with pytest.raises(ValueError, match="width=0"):
        RowMemo(buf, width=0)
    half = ReplayBuffer(8, obs_shape=(1,), action_shape=(1,))
    half.add([1.0], [0.0], 0.0, [0.0], terminated=False, truncated=False)
    with pytest.raises(ValueError, match=r"rows 0…7 requested: expected rows in \[0, 1\)"):
        RowMemo(half, width=1).get(np.array([0, 7]), obs_of)


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (lambda data: data[: len(data) // 2], "BadZipFile"),  # a truncated write
        (lambda data: b"", "the file is empty"),
        (lambda data: b"not a buffer", "ValueError"),
        (lambda data: data[:600] + bytes(200) + data[800:], "BadZipFile"),  # inside an array
    ],
    ids=["truncated", "empty", "foreign", "corrupted"],
)
def test_load_of_a_damaged_file_names_it(
    tmp_path: Path, damage: Callable[[bytes], bytes], reason: str
) -> None:
    buf = ReplayBuffer(5, obs_shape=(3,), action_shape=(2,))
    buf.add(**_batch_of(range(5)))
    path = tmp_path / "real.npz"
    buf.save(path)
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(
        ValueError, match=rf"replay buffer {re.escape(str(path))} cannot be read: .*{reason}"
    ):
        ReplayBuffer.load(path)


def test_load_of_a_missing_file_or_a_single_array_names_it(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"replay buffer .*none\.npz does not exist"):
        ReplayBuffer.load(tmp_path / "none.npz")
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(ValueError, match=r"one\.npy is not a ReplayBuffer file: a single array"):
        ReplayBuffer.load(tmp_path / "one.npy")


@pytest.mark.parametrize(
    ("field", "value", "shown"),
    [("next_obs", math.nan, "nan"), ("reward", math.inf, "inf"), ("action", 1e39, "inf")],
)
def test_add_refuses_a_non_finite_transition(field: str, value: float, shown: str) -> None:
    # A NaN stored is a NaN in some later critic loss, far from where it came from; 1e39 is
    # inf once float32. The whole batch is refused, naming the field and the transition.
    buf = ReplayBuffer(8, obs_shape=(3,), action_shape=(2,))
    batch = _batch_of(range(4))
    batch[field] = batch[field].astype(np.float64)
    batch[field][2] = value
    with pytest.raises(ValueError, match=rf"{field} of transition 2 is not finite \(.*{shown}"):
        buf.add(**batch)
    assert len(buf) == 0 and buf.total_added == 0
    single = _transition(0)
    single["obs"] = np.array([0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match=r"obs of transition 0 is not finite \(\[0\.0, nan"):
        buf.add(**single)


def test_newest_and_keep_newest_across_the_ring() -> None:
    # Capacity 4, six rows added: the ring holds rows 2..5 at storage rows 2, 3, 0, 1.
    buf = ReplayBuffer(4, obs_shape=(1,), action_shape=(1,))
    for r in range(6):
        buf.add([float(r)], [0.0], 0.0, [0.0], terminated=False, truncated=False)
    assert buf.newest(3).tolist() == [3, 0, 1] and buf.newest(10).tolist() == [2, 3, 0, 1]
    assert buf.newest(0).tolist() == [] and buf.newest(-2).tolist() == []
    buf.keep_newest(3)  # rows 3, 4, 5, now stored first
    assert buf.data()["obs"].ravel().tolist() == [3.0, 4.0, 5.0] and buf.total_added == 6
    assert buf.serials(np.arange(3)).tolist() == [3, 4, 5]
    buf.add([6.0], [0.0], 0.0, [0.0], terminated=False, truncated=False)  # fills the ring
    buf.add([7.0], [0.0], 0.0, [0.0], terminated=False, truncated=False)  # overwrites row 3
    assert sorted(buf.data()["obs"].ravel().tolist()) == [4.0, 5.0, 6.0, 7.0]
    assert buf.newest(1).tolist() == [0] and buf.serials(np.array([0])).tolist() == [7]
    buf.keep_newest(4)  # all: nothing moves
    assert buf.newest(4).tolist() == [1, 2, 3, 0]
    buf.keep_newest(0)
    assert len(buf) == 0 and buf.newest(2).tolist() == []
    for bad in (5, -1, True, 1.0):
        with pytest.raises(ValueError, match=rf"count={bad!r}: expected an int in \[0, 0\]"):
            buf.keep_newest(bad)  # type: ignore[arg-type]


def test_load_needs_every_counter(tmp_path: Path) -> None:
    # total_added numbers the rows (serials of the shaping memo, AMPO's newest rows): a file
    # without it, or with fewer rows added than it holds, is damaged, not defaulted.
    buf = ReplayBuffer(4, obs_shape=(3,), action_shape=(2,))
    buf.add(**_batch_of(range(3)))
    buf.save(tmp_path / "full.npz")
    with np.load(tmp_path / "full.npz") as data:
        arrays = dict(data)
    np.savez(tmp_path / "lacking.npz", **{k: v for k, v in arrays.items() if k != "total_added"})
    with pytest.raises(
        ValueError, match=r"lacking\.npz is not a ReplayBuffer file: missing \['total_added'\]"
    ):
        ReplayBuffer.load(tmp_path / "lacking.npz")
    np.savez(tmp_path / "fewer.npz", **{**arrays, "total_added": np.asarray(2)})
    with pytest.raises(ValueError, match="total_added=2 is less than size=3"):
        ReplayBuffer.load(tmp_path / "fewer.npz")
    assert ReplayBuffer.load(tmp_path / "full.npz").total_added == 3
