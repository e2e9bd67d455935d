"""A TorchRL replay buffer for one-transition-per-step writes: rows are staged, then written in chunks."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

__all__ = ["StagedReplayBuffer"]


class StagedReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` that DSC writes one transition at a time.

    DSC extends each option's buffer with a row or two per step and samples a batch from it per step. This buffer
    keeps TorchRL's storage, writer and sampler, and changes when they are called:

    * :meth:`extend` **stages** rows (``[n]``, ``n <= write_interval``) in a small tensordict of its own; they are
      written to the storage with one TorchRL ``extend`` once ``write_interval`` rows are staged, and on
      :meth:`flush` and every read of the buffer as a whole (``state_dict``, ``dumps``, ``rb[i]``, iteration, ...).
      A larger write, or one of another structure, goes to TorchRL's ``extend`` at once (after a flush).
    * :meth:`sample` draws uniformly, with replacement, over **every** extended row, staged ones included: the
      ``i``-th row ever extended has index ``i`` (``torch.randint(len(self), (batch_size,))``, the draw of TorchRL's
      ``RandomSampler``). So with the same random state a batch is the one a buffer written at every step gives,
      whatever ``write_interval`` is. The batch holds the stored entries and ``"index"``.
    * Once the storage is full, every write goes to TorchRL's ``extend`` (rows are overwritten in its order).

    Args:
        capacity: rows the storage holds (allocated at the first write).
        batch_size: rows per :meth:`sample`.
        write_interval: rows staged before one TorchRL ``extend`` (1: every ``extend`` is TorchRL's).
        device: where the storage lives (default: the CPU).

    Examples:
        >>> rb = StagedReplayBuffer(100, batch_size=4, write_interval=8)
        >>> _ = rb.extend(TensorDict({"observation": torch.zeros(2, 1)}, [2]))
        >>> _ = rb.extend(TensorDict({"observation": torch.ones(3, 1)}, [3]))
        >>> len(rb), len(rb.storage), rb.staged
        (5, 0, 5)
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
        self.capacity = int(capacity)
        self.write_interval = int(write_interval)
        self._stage: TensorDictBase | None = None  # write_interval rows; the first ``staged`` are in use
        self._stage_keys: list = []
        self._stage_leaves: list[torch.Tensor] | None = None  # the stage's leaves, in _stage_keys' order
        self._n_staged = 0
        self._stored: list[torch.Tensor] | None = None  # the storage's filled rows, one view per stage key
        self._stored_as_staged = True  # whether the storage holds exactly the stage's entries

    # ------------------------------------------------------------------ size
    def __len__(self) -> int:
        return len(self.storage) + self._n_staged

    @property
    def staged(self) -> int:
        """Rows extended but not yet written to the storage."""
        return self._n_staged

    # ------------------------------------------------------------------ writing
    def extend(self, tensordicts: TensorDictBase, *, update_priority: bool | None = None) -> torch.Tensor:
        """Add rows ``[n]``; returns the indices :meth:`sample` knows them by."""
        if not isinstance(tensordicts, TensorDictBase):
            raise ValueError(f"{type(self).__name__} only accepts TensorDictBase data, got {type(tensordicts)}")
        n = tensordicts.batch_size[0] if tensordicts.batch_dims == 1 else -1
        if 0 < n <= self.write_interval and self.write_interval > 1 and len(self) + n <= self.capacity:
            keys = [k for k in tensordicts.keys(True, True) if k != "index"]
            if self._stage is None:
                self._allocate_stage(tensordicts)
            if self._stage is not None and keys == self._stage_keys:
                return self._stage_rows([tensordicts.get(k) for k in keys])
        self.flush()
        index = super().extend(tensordicts, update_priority=update_priority)
        self._stored = None
        return index

    def _allocate_stage(self, example: TensorDictBase) -> None:
        stage = example[:1].exclude("index").expand(self.write_interval).clone()
        self._stage = stage
        self._stage_keys = list(stage.keys(True, True))
        self._stage_leaves = None

    def _leaves(self) -> list[torch.Tensor]:
        if self._stage_leaves is None:
            self._stage_leaves = [self._stage.get(k) for k in self._stage_keys]  # type: ignore[union-attr]
        return self._stage_leaves

    def _stage_rows(self, values: list[torch.Tensor]) -> torch.Tensor:
        n = values[0].shape[0]
        if self._n_staged + n > self.write_interval:
            self.flush()
        start = self._n_staged
        for dest, value in zip(self._leaves(), values):
            dest[start:start + n] = value
        self._n_staged += n
        index = torch.arange(len(self.storage) + start, len(self.storage) + start + n)
        if self._n_staged == self.write_interval:
            self.flush()
        return index

    def flush(self) -> None:
        """Write the staged rows to the storage (one TorchRL ``extend``)."""
        if not self._n_staged:
            return
        rows = self._stage[: self._n_staged]  # type: ignore[index]
        self._n_staged = 0
        super().extend(rows.clone())
        self._stored = None

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int | None = None, return_info: bool = False, include_info=None) -> TensorDictBase:
        """A uniform batch, with replacement, over every extended row (staged ones included), with ``"index"``."""
        if return_info or include_info is not None or len(self.transform) or self._stage is None:
            self.flush()
            return super().sample(batch_size, return_info=return_info, include_info=include_info)
        b = self.batch_size if batch_size is None else int(batch_size)
        if b is None:
            raise RuntimeError(f"{type(self).__name__}.sample: no batch_size given and none set")
        stored, total = len(self.storage), len(self)
        if total == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        if stored and self._stored is None:
            rows = self.storage.get(slice(None))
            self._stored_as_staged = {k for k in rows.keys(True, True) if k != "index"} == set(self._stage_keys)
            self._stored = [rows.get(k) for k in self._stage_keys] if self._stored_as_staged else None
        if not self._stored_as_staged:  # other entries were written (an extend of another structure)
            self.flush()
            return super().sample(batch_size)
        index = torch.randint(0, total, (b,), device=self.storage.device)
        values: list[torch.Tensor]
        if not self._n_staged:
            values = [leaf.index_select(0, index) for leaf in self._stored]  # type: ignore[union-attr]
        elif not stored:
            values = [leaf.index_select(0, index) for leaf in self._leaves()]
        else:
            staged = index >= stored
            old, new = index.clamp(max=stored - 1), (index - stored).clamp(min=0)
            values = [torch.where(staged.view(-1, *[1] * (a.dim() - 1)), s.index_select(0, new), a.index_select(0, old))
                      for a, s in zip(self._stored, self._leaves())]  # type: ignore[arg-type]
        out = TensorDict(dict(zip(self._stage_keys, values)), batch_size=[b], device=self.storage.device)
        out.set("index", index)
        return out

    # ------------------------------------------------------------------ the filled rows, for checkpoints
    def filled_state(self) -> dict[str, Any]:
        """The stored rows and the writer's state, tensors and ints only: ``{"size", "data", "writer"}`` (``"data"``
        and ``"writer"`` absent when empty); :meth:`load_filled_state` restores it into a buffer of the same
        capacity."""
        self.flush()
        n = len(self.storage)
        if n == 0:
            return {"size": 0}
        # clone: a view would be saved with the storage's whole capacity
        data = self.storage.get(slice(None)).exclude("index").clone()
        return {"size": n, "data": data.to_dict(), "writer": self.writer.state_dict()}

    def load_filled_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`filled_state`'s output (the buffer is emptied first)."""
        self.empty()
        if state["size"] == 0:
            return
        self.flush()
        super().extend(TensorDict(state["data"], batch_size=[state["size"]]))
        self.writer.load_state_dict(state["writer"])
        self._stored = None

    # ------------------------------------------------------------------ everything else reads the storage
    def __getstate__(self) -> dict[str, Any]:
        # the cached leaves would be copied apart from the tensordicts they belong to (deepcopy, pickle)
        state = super().__getstate__()
        state.update(_stage_leaves=None, _stored=None)
        return state

    def state_dict(self) -> dict[str, Any]:
        self.flush()
        return super().state_dict()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._n_staged, self._stored = 0, None
        super().load_state_dict(state_dict)

    def dumps(self, path):
        self.flush()
        return super().dumps(path)

    def loads(self, path):
        self._n_staged, self._stored = 0, None
        return super().loads(path)

    def empty(self, *args, **kwargs):
        self._n_staged, self._stored = 0, None
        return super().empty(*args, **kwargs)

    def add(self, data: TensorDictBase) -> int:
        self.flush()
        self._stored = None
        return super().add(data)

    def __getitem__(self, index):
        self.flush()
        return super().__getitem__(index)

    def __iter__(self):
        self.flush()
        return super().__iter__()
