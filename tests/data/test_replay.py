"""StagedReplayBuffer samples exactly what TorchRL's TensorDictReplayBuffer written at every step samples, and
round-trips through TorchRL's state_dict / dumps with its staged rows."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_dsc.data import StagedReplayBuffer


def _rows(start: int, n: int) -> TensorDict:
    x = torch.arange(start, start + n, dtype=torch.float32).unsqueeze(-1)
    return TensorDict(
        {
            "observation": x.expand(n, 6) + torch.randn(n, 6),
            "action": x.expand(n, 2).clone(),
            "next": {"observation": x.expand(n, 6) + 1, "reward": -x, "terminated": x > 5, "done": x > 5},
        },
        [n],
    )


def _assert_same(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert a.get(key).dtype == b.get(key).dtype, key
        assert torch.equal(a.get(key), b.get(key)), key


@pytest.mark.parametrize(("capacity", "interval"), [(40, 1), (40, 3), (40, 8), (150, 64)])
def test_samples_equal_torchrl_buffer_written_every_step(capacity, interval):
    """Through staging, flushes, a write bigger than the interval and the wrap-around past the capacity."""
    ref = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=16)
    rb = StagedReplayBuffer(capacity, 16, write_interval=interval)
    i = 0
    for step in range(capacity + 20):
        n = 11 if step == 7 else (1 if step % 5 else 2)
        data = _rows(i, n)
        idx_ref, idx = ref.extend(data.clone()), rb.extend(data.clone())
        i += n
        assert torch.equal(idx_ref.reshape(-1), idx.reshape(-1))
        assert len(rb) == len(ref)
        torch.manual_seed(step)
        expected = ref.sample()
        torch.manual_seed(step)
        _assert_same(expected, rb.sample())
    assert i > capacity  # the buffer wrapped around
    rb.flush()
    assert rb.staged == 0
    _assert_same(ref[:], rb[:])
    assert ref.writer._cursor == rb.writer._cursor


def test_staged_rows_are_sampled_and_kept_in_state_dict_and_dumps(tmp_path):
    rb = StagedReplayBuffer(100, 8, write_interval=16)
    rb.extend(_rows(0, 1))
    rb.extend(_rows(1, 5))
    assert (len(rb), len(rb.storage), rb.staged) == (6, 0, 6)
    torch.manual_seed(0)
    sample = rb.sample(200)
    assert sample.batch_size == torch.Size([200])
    assert set(sample["index"].tolist()) == set(range(6))  # staged rows are drawn too
    assert torch.equal(sample["action"][:, 0], sample["index"].float())
    state = rb.state_dict()
    assert rb.staged == 0 and len(rb.storage) == 6
    other = StagedReplayBuffer(100, 8, write_interval=16)
    other.load_state_dict(state)
    _assert_same(rb[:], other[:])
    rb.extend(_rows(6, 2))
    rb.dumps(tmp_path / "rb")
    loaded = StagedReplayBuffer(100, 8, write_interval=16)
    loaded.loads(tmp_path / "rb")
    assert len(loaded) == 8
    _assert_same(rb[:], loaded[:])
    loaded.extend(_rows(8, 1))  # staging resumes after a load
    assert loaded.staged == 1 and len(loaded) == 9


def test_a_write_of_another_structure_goes_to_torchrl_after_the_staged_rows():
    ref = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    rb = StagedReplayBuffer(100, 4, write_interval=8)
    for start in (0, 2):
        data = _rows(start, 2)
        ref.extend(data.clone())
        rb.extend(data.clone())
    assert rb.staged == 4
    other = _rows(4, 1)
    other.set("extra", torch.zeros(1, 3))
    ref.extend(other.clone())
    rb.extend(other.clone())
    assert rb.staged == 0 and len(rb.storage) == len(ref) == 5
    _assert_same(ref[:], rb[:])


def test_empty_buffer_refuses_to_sample_and_empty_drops_staged_rows():
    rb = StagedReplayBuffer(10, 4, write_interval=8)
    with pytest.raises(RuntimeError, match="empty"):
        rb.sample()
    rb.extend(_rows(0, 1))
    rb.extend(_rows(1, 3))
    rb.empty()
    assert len(rb) == 0 and rb.staged == 0
    with pytest.raises(ValueError, match="write_interval"):
        StagedReplayBuffer(10, 4, write_interval=0)


def test_a_checkpoint_restored_into_a_used_buffer_then_wraps_as_torchrl():
    from torchrl_dsc.checkpoint import buffer_state, load_buffer_state

    ref = TensorDictReplayBuffer(storage=LazyTensorStorage(20), batch_size=4)
    rb = StagedReplayBuffer(20, 4, write_interval=8)
    for i in range(26):  # wrapped: the cursor is not at the end of the filled rows
        data = _rows(i, 1)
        ref.extend(data.clone())
        rb.extend(data.clone())
    state, ref_state = buffer_state(rb), buffer_state(ref)
    assert state["writer"]["_cursor"] == ref_state["writer"]["_cursor"] == 6
    for i in range(3):  # both buffers already hold other rows when the state is restored
        data = _rows(100 + i, 1)
        ref.extend(data.clone())
        rb.extend(data.clone())
    load_buffer_state(rb, state)
    load_buffer_state(ref, ref_state)
    for i in range(30, 47):
        data = _rows(i, 1)
        ref.extend(data.clone())
        rb.extend(data.clone())
        torch.manual_seed(i)
        expected = ref.sample()
        torch.manual_seed(i)
        _assert_same(expected, rb.sample())
    _assert_same(ref[:], rb[:])
    assert ref.writer._cursor == rb.writer._cursor


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copy_keeps_its_staged_rows_and_stages_into_its_own_storage(how):
    import copy
    import pickle

    rb = StagedReplayBuffer(100, 4, write_interval=8)
    rb.extend(_rows(0, 1))
    rb.extend(_rows(1, 2))
    other = copy.deepcopy(rb) if how == "deepcopy" else pickle.loads(pickle.dumps(rb))
    assert other.staged == 3 and len(other) == 3
    data = _rows(3, 3)
    other.extend(data.clone())
    rb.extend(data.clone())
    assert len(rb) == len(other) == 6
    _assert_same(rb[:], other[:])
    assert other[:]["action"][:, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_sampling_after_a_write_that_adds_an_entry_returns_it_as_torchrl():
    ref = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    rb = StagedReplayBuffer(100, 4, write_interval=8)
    data = _rows(0, 2)
    ref.extend(data.clone())
    rb.extend(data.clone())
    other = _rows(2, 1)
    other.set("extra", torch.ones(1, 3))
    ref.extend(other.clone())
    rb.extend(other.clone())
    torch.manual_seed(0)
    expected = ref.sample()
    torch.manual_seed(0)
    _assert_same(expected, rb.sample())


def test_filled_state_holds_the_filled_rows_and_the_writer():
    """filled_state (what a checkpoint stores) holds the stored rows, staged ones included, and the writer's state;
    load_filled_state restores them into a used buffer, which then samples and wraps as the original."""
    rb = StagedReplayBuffer(20, 4, write_interval=8)
    for i in range(26):
        rb.extend(_rows(i, 1))
    state = rb.filled_state()
    assert state["size"] == 20 and state["data"]["action"].shape == (20, 2)
    other = StagedReplayBuffer(20, 4, write_interval=8)
    other.extend(_rows(100, 3))
    other.load_filled_state(state)
    for i in range(30, 37):
        data = _rows(i, 1)
        rb.extend(data.clone())
        other.extend(data.clone())
        torch.manual_seed(i)
        expected = rb.sample()
        torch.manual_seed(i)
        _assert_same(expected, other.sample())
    assert StagedReplayBuffer(20, 4).filled_state() == {"size": 0}
