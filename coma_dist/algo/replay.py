"""An episode replay buffer for the value-based learners: whole episodes, padded to the episode limit.

Episodes go in as ``EpisodeBatch`` rows (any padding length up to the limit) and overwrite
the oldest once ``capacity`` are held (a ring, as pymarl's ``ReplayBuffer``). ``sample`` draws
``k`` distinct stored episodes uniformly with the buffer's own generator and returns them as
one batch cut after its longest episode. The buffer, its write position and its generator
are part of the learner's checkpoint, so a resumed run samples what it would have.
"""

from __future__ import annotations

import torch

from coma_dist.algo.episode import EpisodeBatch

STORED = ("obs", "state", "avail_actions", "actions", "reward", "terminated", "truncated", "filled")
PER_EPISODE = ("noise",)  # one value per episode (MAVEN's z), no time axis


class EpisodeReplay:
    def __init__(self, capacity: int, episode_limit: int, seed: int) -> None:
        self.capacity, self.limit = capacity, episode_limit
        self.data: dict[str, torch.Tensor] = {}  # allocated by the first episodes (their shapes and dtypes)
        self.size = self.next = 0
        self.generator = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        return self.size

    def _allocate(self, batch: EpisodeBatch) -> None:
        for name in STORED:
            x = getattr(batch, name)
            rows = self.limit + (x.shape[1] > batch.max_t)  # the +1 row where the field has one
            self.data[name] = torch.zeros((self.capacity, rows, *x.shape[2:]), dtype=x.dtype)
        for name in PER_EPISODE:
            self.data[name] = torch.zeros(self.capacity, dtype=getattr(batch, name).dtype)

    def add(self, batch: EpisodeBatch) -> None:
        """Store every episode of ``batch`` (on the CPU), the oldest overwritten when full."""
        if batch.max_t > self.limit:
            raise ValueError(f"episodes of {batch.max_t} steps do not fit a buffer for {self.limit}-step episodes")
        if not self.data:
            self._allocate(batch)
        slots = (self.next + torch.arange(batch.batch_size)) % self.capacity
        for name in STORED:
            x = getattr(batch, name).cpu()
            store = self.data[name]
            store[slots] = 0
            store[slots, : x.shape[1]] = x
        for name in PER_EPISODE:
            self.data[name][slots] = getattr(batch, name).cpu()
        self.next = int((self.next + batch.batch_size) % self.capacity)
        self.size = min(self.capacity, self.size + batch.batch_size)

    def sample(self, k: int) -> EpisodeBatch:
        """``k`` distinct stored episodes, uniformly, as one batch cut after its longest episode."""
        if k > self.size:
            raise ValueError(f"cannot sample {k} episodes from a buffer holding {self.size}")
        picked = torch.randperm(self.size, generator=self.generator)[:k]
        rows = {name: store[picked] for name, store in self.data.items()}
        length = int(rows["filled"].any(0).nonzero().max()) + 1 if bool(rows["filled"].any()) else 1
        cut = {name: x[:, : length + (x.shape[1] > self.limit)] for name, x in rows.items() if name in STORED}
        cut.update({name: rows[name] for name in PER_EPISODE})
        zeros = torch.zeros(cut["actions"].shape, dtype=torch.float32)  # the behaviour's numbers: not used here
        return EpisodeBatch(**cut, behaviour_probs=zeros, epsilon=zeros[:, :, 0])

    def state_dict(self) -> dict:
        return {
            "data": {name: x[: self.size].clone() for name, x in self.data.items()},
            "size": self.size,
            "next": self.next,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, sd: dict) -> None:
        self.size, self.next = int(sd["size"]), int(sd["next"])
        self.data = {}
        for name, saved in sd["data"].items():
            store = torch.zeros((self.capacity, *saved.shape[1:]), dtype=saved.dtype)
            store[: self.size] = saved
            self.data[name] = store
        for name in PER_EPISODE if self.data else ():  # a checkpoint from before the field: zeros, as they had
            self.data.setdefault(name, torch.zeros(self.capacity, dtype=torch.int64))
        self.generator.set_state(sd["generator"])
