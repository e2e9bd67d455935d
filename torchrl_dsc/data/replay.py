"""A TorchRL replay buffer for one-transition-per-step writes: staged writes, uniform sampling on plain tensors."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.data.replay_buffers.storages import TensorStorage
from torchrl.data.replay_buffers.writers import RoundRobinWriter

__all__ = ["StagedReplayBuffer"]

_EMPTY_ERROR = "Cannot sample from an empty storage."


class StagedReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` with uniform sampling that is cheap to write to and
    sample from one small batch at a time, as DSC does at every step (one transition into each option's buffer, one
    batch out of each).

    On a CPU, TorchRL's ``extend`` costs about 0.5 ms whatever its size and ``sample`` about 0.35 ms, more than the
    rest of a collection step. This buffer:

    * **stages** extended rows: they are copied straight into the storage's preallocated tensors, just past its
      filled rows, and TorchRL's ``extend`` registers them (cursor, length) once every ``write_interval`` rows and on
      :meth:`flush`, ``state_dict``, ``dumps``, ``add`` and any other read of the buffer as a whole;
    * **samples the staged rows too**: an index is drawn uniformly over ``len(self)`` = stored + staged rows, with the
      very call of TorchRL's ``RandomSampler`` (``torch.randint`` with the storage's generator), and row ``i`` is
      the ``i``-th row ever extended. So with the same random state it returns exactly the batch that a plain
      ``TensorDictReplayBuffer`` written at every step would (``tests/data/test_replay.py``), whatever
      ``write_interval`` is;
    * gathers a batch with one ``index_select`` per entry of the storage's tensors instead of going through the
      sampler, storage and collate machinery. The batch has the storage's entries and ``"index"``, as TorchRL's.

    Everything else (``rb[i]``, iteration, priorities of a subclass, the writer's state) is TorchRL's, after a
    :meth:`flush`. The first write (which allocates the storage), a write of a different structure, more than
    ``write_interval`` rows at once, and every write once the buffer would wrap around its capacity go straight to
    TorchRL's ``extend`` (so the oldest rows are overwritten in TorchRL's order). Unlike TorchRL's, ``extend`` does
    not write ``"index"`` into the tensordict it is given (the returned indices say where its rows went).

    Args:
        capacity: rows the storage holds (a ``LazyTensorStorage``, allocated at the first write).
        batch_size: rows per :meth:`sample`.
        write_interval: rows staged before TorchRL's ``extend`` registers them (1: at every ``extend``).
        device: where the storage lives (default: the CPU).

    Examples:
        >>> rb = StagedReplayBuffer(100, batch_size=4, write_interval=8)
        >>> _ = rb.extend(TensorDict({"observation": torch.zeros(2, 1)}, [2]))  # allocates the storage
        >>> _ = rb.extend(TensorDict({"observation": torch.ones(3, 1)}, [3]))
        >>> len(rb), len(rb.storage), rb.staged
        (5, 2, 3)
        >>> sorted(rb.sample().keys())
        ['index', 'observation']
        >>> rb.flush()
        >>> len(rb), len(rb.storage), rb.staged
        (5, 5, 0)
    """

    def __init__(self, capacity: int, batch_size: int, write_interval: int = 64,
                 device: torch.device | str | None = None) -> None:
        if int(write_interval) < 1:
            raise ValueError(f"StagedReplayBuffer: write_interval must be >= 1, got {write_interval}")
        storage = LazyTensorStorage(int(capacity), device="cpu" if device is None else device)
        super().__init__(storage=storage, batch_size=int(batch_size))
        self.write_interval = int(write_interval)
        self._n_staged = 0
        self._source: TensorDictBase | None = None  # the storage's tensordict the caches below were read from
        self._keys: tuple = ()  # its entries, "index" aside
        self._leaves: list[torch.Tensor] = []
        self._check_plain()

    def _check_plain(self) -> None:
        if not isinstance(self._storage, TensorStorage) or self._storage.ndim != 1:
            raise ValueError("StagedReplayBuffer: needs a one-dimensional tensor storage")
        if type(self._sampler) is not RandomSampler or not isinstance(self._writer, RoundRobinWriter):
            raise ValueError("StagedReplayBuffer: needs TorchRL's RandomSampler and round-robin writer")

    # ------------------------------------------------------------------ size
    def __len__(self) -> int:
        return len(self._storage) + self._n_staged

    @property
    def staged(self) -> int:
        """Rows extended but not yet registered with the storage."""
        return self._n_staged

    def _storage_leaves(self) -> bool:
        """Refresh the cached entries of the storage; False while it is not allocated."""
        storage = self._storage
        if not storage.initialized:
            return False
        source = storage._storage
        if source is not self._source:
            self._source = source
            items = [(k, v) for k, v in source.items(True, True) if k != "index"]
            self._keys = tuple(k for k, _ in items)
            self._leaves = [v for _, v in items]
        return True

    # ------------------------------------------------------------------ writing
    def extend(self, tensordicts: TensorDictBase, *, update_priority: bool | None = None) -> torch.Tensor:
        """Add rows (``[n]``); returns their storage indices."""
        if not isinstance(tensordicts, TensorDictBase):
            raise ValueError(f"{type(self).__name__} only accepts TensorDictBase data, got {type(tensordicts)}")
        if tensordicts.batch_dims == 1:
            items = [(k, v) for k, v in tensordicts.items(True, True) if k != "index"]
            index = self.stage_rows(tuple(k for k, _ in items), [v for _, v in items])
            if index is not None:
                return index
        return self._torchrl_extend(tensordicts, update_priority)

    def stage_rows(self, keys: tuple, values: list[torch.Tensor]) -> torch.Tensor | None:
        """:meth:`extend` with the rows given as their leaves: ``values[i]`` (``[n, ...]``) is entry ``keys[i]``
        (named as ``TensorDict.items(True, True)`` names it). The rows are staged without building a tensordict;
        returns their storage indices, or None where they cannot be staged (``keys`` are not the storage's entries
        in its order, the storage is not allocated yet, more than ``write_interval`` rows, the rows would wrap
        around the storage, ...): then nothing was written, and the caller extends a tensordict instead (which
        :meth:`extend` itself does)."""
        n = values[0].shape[0] if values else 0
        if (self.write_interval <= 1 or len(self._transform) or not self._storage_leaves()
                or (n and keys != self._keys)):  # (no rows: nothing to write, whatever their entries)
            return None
        stored = len(self._storage)
        start = stored + self._n_staged
        if n > self.write_interval or start + n > self._storage.max_size or self._writer._cursor != stored:
            return None  # (staged rows go where TorchRL's cursor would put them)
        if n == 0:
            return torch.zeros(0, dtype=torch.long)
        if self._n_staged + n > self.write_interval:
            self.flush()  # the staged rows are stored now; this write still starts at ``start``
        for dest, value in zip(self._leaves, values):
            dest[start:start + n] = value
        self._n_staged += n
        index = torch.arange(start, start + n)
        if self._n_staged >= self.write_interval:
            self.flush()
        return index

    def _torchrl_extend(self, tensordicts: TensorDictBase, update_priority) -> torch.Tensor:
        self.flush()
        index = super().extend(tensordicts, update_priority=update_priority)
        self._source = None  # the write may have allocated the storage or added entries to it
        return index

    def add(self, data: TensorDictBase) -> int:
        self.flush()
        index = super().add(data)
        self._source = None
        return index

    def flush(self) -> None:
        """Register the staged rows with TorchRL's storage and writer (one ``extend``).

        They were staged at the writer's cursor (the end of the filled rows); set ``writer._cursor`` only after a
        flush.
        """
        n = self._n_staged
        if n == 0:
            return
        stored = len(self._storage)
        if self._writer._cursor != stored:
            raise RuntimeError(f"{type(self).__name__}.flush: the writer's cursor moved to {self._writer._cursor} "
                               f"while {n} rows were staged at {stored}; flush before moving it")
        self._n_staged = 0
        # clone: the rows are already in place, and writing a tensor onto itself is refused
        rows = self._storage._storage[stored:stored + n].exclude("index").clone()
        super().extend(rows)
        self._source = None

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int | None = None, return_info: bool = False, include_info=None) -> TensorDictBase:
        """A uniform batch (with replacement) over every extended row, staged ones included."""
        if len(self._transform) or return_info or include_info is not None or not self._storage_leaves():
            self.flush()
            return super().sample(batch_size, return_info=return_info, include_info=include_info)
        b = self._batch_size if batch_size is None else int(batch_size)
        if b is None:
            raise RuntimeError(f"{type(self).__name__}.sample: no batch_size given and none set")
        storage = self._storage
        total = len(self)
        if total == 0:
            raise RuntimeError(_EMPTY_ERROR)
        index = torch.randint(0, total, (b,), generator=storage._rng, device=getattr(storage, "device", None))
        tree: dict = {}
        for key, leaf in zip(self._keys, self._leaves):
            value = leaf.index_select(0, index)
            if isinstance(key, tuple):
                node = tree
                for part in key[:-1]:
                    node = node.setdefault(part, {})
                node[key[-1]] = value
            else:
                tree[key] = value
        tree["index"] = index
        size = torch.Size([b])

        def make(node: dict) -> TensorDict:  # every entry is [b, ...]: the unchecked constructor
            return TensorDict._new_unsafe({k: make(v) if isinstance(v, dict) else v for k, v in node.items()},
                                          batch_size=size, device=index.device)

        return make(tree)

    # ------------------------------------------------------------------ everything else reads the storage
    def __getstate__(self) -> dict[str, Any]:
        # the cached views would be copied apart from the storage they view (deepcopy, pickle): rebuild them
        state = super().__getstate__()
        state.update(_source=None, _keys=(), _leaves=[])
        return state

    def state_dict(self) -> dict[str, Any]:
        self.flush()
        return super().state_dict()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        self._n_staged, self._source = 0, None

    def dumps(self, path):
        self.flush()
        return super().dumps(path)

    def loads(self, path):
        out = super().loads(path)
        self._n_staged, self._source = 0, None
        return out

    def empty(self, *args, **kwargs):
        self._n_staged = 0
        out = super().empty(*args, **kwargs)
        self._source = None
        return out

    def __getitem__(self, index):
        self.flush()
        return super().__getitem__(index)

    def __iter__(self):
        self.flush()
        return super().__iter__()
