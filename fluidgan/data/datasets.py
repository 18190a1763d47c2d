# Torch datasets of pairs: rendered on the fly (iterable, each worker owns a contiguous slice of the
# samples) or read from the checksummed cache (map-style); paired for Pix2Pix, unpaired for CycleGAN,
# or consecutive frames of one camera path (temporal pairs).
from __future__ import annotations

import json
from collections import defaultdict
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, get_worker_info

from fluidgan.data.cache import CorruptSample, PairCache, decode_sample, sample_layout
from fluidgan.data.pairs import Pair, sample_key
from fluidgan.data.source import Key, PairFactory, shard_range


def unpaired_partners(keys: list[Key], seed: int = 0) -> dict[Key, Key]:
    """A bijection key -> partner key within each sequence whose partner has another frame (when the
    sequence has more than one) and another camera draw: CycleGAN's B of sample i is the target of
    partner(i). Frames are shuffled with `seed` and sent one step along the shuffled cycle (a
    derangement); cameras are permuted per frame. Each target is used exactly once per epoch."""
    by_seq: dict[int, dict[int, list[int]]] = defaultdict(lambda: defaultdict(list))
    for s, f, c in keys:
        by_seq[s][f].append(c)
    out = {}
    for s, frames in by_seq.items():
        rng = np.random.default_rng([int(seed), int(s), 0xC7C1E])
        fs = sorted(frames)
        cams = sorted(frames[fs[0]])
        if any(sorted(frames[f]) != cams for f in fs):
            raise ValueError(f"unpaired pairing needs the same cameras on every frame of sequence {s}")
        order = [fs[i] for i in rng.permutation(len(fs))]
        for i, f in enumerate(order):
            g = order[(i + 1) % len(order)]
            perm = rng.permutation(len(cams))
            for j, c in enumerate(cams):
                out[(s, f, c)] = (s, g, cams[perm[j]])
    return out


def to_tensors(a: Pair, b: Pair | None = None) -> dict[str, Any]:
    """One dataset item: A = input of `a`, B = target of `b` (or of `a` when paired), both (3,H,W)
    float32 in [-1,1] (A (4,H,W) when `a` has a mesh_mask: the mask as channel 4, -1 / 1; then, when `a`
    has a background (PairSettings.mesh_background), its 3 channels in [-1,1] last); mask (1,H,W)
    float target coverage of B's pair; mask_A (1,H,W) input coverage; meta {"A": meta of a, "B": meta of b}."""
    b = a if b is None else b
    # a cached image is a (H,W,3) view of stored (3,H,W) planes: the transpose is contiguous, no copy
    img = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))).mul(2.0).sub_(1.0)
    msk = lambda m: torch.from_numpy(np.asarray(m, np.float32))[None]  # (1,H,W)
    A = img(a.input)
    if a.mesh_mask is not None:  # PairSettings.mesh_input: the mesh mask is channel 4 of A, in {-1, 1}
        A = torch.cat([A, msk(a.mesh_mask).mul(2.0).sub_(1.0)])  # (4,H,W)
    if a.background is not None:  # PairSettings.mesh_background: A's last 3 channels, the scene without fluid
        A = torch.cat([A, img(a.background)])  # (C+3,H,W)
    return {"A": A, "B": img(b.target), "mask": msk(b.mask), "mask_A": msk(a.input_mask),
            "meta": {"A": a.meta, "B": b.meta}}


ITEM_KEYS = ("A", "B", "mask", "mask_A")  # the image tensors of one item
NEXT = "_next"  # suffix of frame t+1's tensors and meta in a temporal item (A_next, B_next, ...)


def temporal_keys(keys: list[Key]) -> list[tuple[Key, Key]]:
    """(frame t, frame t+1) key pairs of one sequence and camera index, in `keys` order: every key
    whose next frame is in `keys` too. With camera paths (PairSettings.camera_path) both are frames
    of one camera path."""
    present = set(keys)
    return [(k, (k[0], k[1] + 1, k[2])) for k in keys if (k[0], k[1] + 1, k[2]) in present]


def with_next(item: dict[str, Any], nxt: dict[str, Any]) -> dict[str, Any]:
    """One temporal item: `item`'s tensors and meta (frame t) plus `nxt`'s (frame t+1) under the
    NEXT suffix: A_next, B_next, mask_next, mask_A_next, meta {"A", "B", "A_next", "B_next"}."""
    out = {**item, **{k + NEXT: nxt[k] for k in ITEM_KEYS}}
    out["meta"] = {**item["meta"], "A" + NEXT: nxt["meta"]["A"], "B" + NEXT: nxt["meta"]["B"]}
    return out


def split_next(batch: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A temporal batch as two plain batches (frame t, frame t+1), each with its own meta list; the
    inverse is `join_next`. Other keys stay with frame t."""
    now = {k: v for k, v in batch.items() if not k.endswith(NEXT) and k != "meta"}
    nxt = {k[:-len(NEXT)]: v for k, v in batch.items() if k.endswith(NEXT)}
    now["meta"] = [{"A": m["A"], "B": m["B"]} for m in batch["meta"]]
    nxt["meta"] = [{"A": m["A" + NEXT], "B": m["B" + NEXT]} for m in batch["meta"]]
    return now, nxt


def join_next(now: dict[str, Any], nxt: dict[str, Any]) -> dict[str, Any]:
    """The temporal batch of `split_next`'s two halves."""
    out = {**{k: v for k, v in now.items() if k != "meta"},
           **{k + NEXT: v for k, v in nxt.items() if k != "meta"}}
    out["meta"] = [{**a, "A" + NEXT: b["A"], "B" + NEXT: b["B"]} for a, b in zip(now["meta"], nxt["meta"])]
    return out


def collate_pairs(items: list[dict]) -> dict[str, Any]:
    """Stack every tensor of the items (A/B/mask/mask_A, and their _next twins in temporal items) to
    (B,C,H,W); meta stays a list of dicts."""
    keys = [k for k, val in items[0].items() if isinstance(val, torch.Tensor)]
    if len(items) == 1:  # batch 1: a view, no copy (each item's tensors are its own fresh buffers)
        out = {k: items[0][k][None] for k in keys}
    else:
        out = {}
        for k in keys:
            ts = [it[k] for it in items]
            buf = None
            if get_worker_info() is not None:  # stack straight into shared memory: no copy to send it
                shape = (len(ts),) + tuple(ts[0].shape)
                buf = _shared_empty(int(np.prod(shape)) * 4).view(torch.float32).view(shape)
            out[k] = torch.stack(ts, out=buf)
    out["meta"] = [it["meta"] for it in items]
    return out


def worker_shard() -> tuple[int, int]:
    """(shard, num_shards) of this process: DDP rank x DataLoader worker."""
    info = get_worker_info()
    wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
    rank, world = 0, 1
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
    return rank * nw + wid, world * nw


def _shared_empty(nbytes: int) -> torch.Tensor:
    """(nbytes,) uint8 CPU tensor in shared memory, not initialised (no copy when sent between processes)."""
    try:
        storage = torch.UntypedStorage._new_shared(nbytes)
    except (AttributeError, TypeError):  # private API moved: allocate, then move to shared memory
        return torch.empty(nbytes, dtype=torch.uint8).share_memory_()
    return torch.empty(0, dtype=torch.uint8).set_(storage)


def _sample_tensors(store: torch.Tensor, n: int) -> tuple[dict[str, torch.Tensor], dict] | None:
    """Item tensors of one raw format-2 sample held in the first `n` bytes of the uint8 tensor
    `store`, all of them views of `store` (one storage to send from a worker): A/B = input/target
    planes mapped in place to [-1,1] (x*2-1, as `to_tensors`), masks converted to float32 into the
    space after byte n (else new tensors). Returns (tensors, meta), or None for a compressed sample or one
    with a mesh_mask or a background."""
    buf = store[:n]
    layout = sample_layout(buf.numpy())
    if layout is None:
        return None
    off, dtype = layout
    if "mesh_mask" in dtype.names or "background" in dtype.names:  # A gains planes: built by to_tensors
        return None
    tail = -(-n // 64) * 64  # float masks go here, 64-byte aligned
    out = {}
    for name, key in (("input", "A"), ("target", "B")):
        sub, start = dtype.fields[name][0], off + dtype.fields[name][1]
        t = buf[start:start + sub.itemsize].view(torch.float32).view(sub.shape)
        out[key] = t.mul_(2.0).sub_(1.0)
    for name, key in (("mask", "mask"), ("input_mask", "mask_A")):
        sub, start = dtype.fields[name][0], off + dtype.fields[name][1]
        src = buf[start:start + sub.itemsize].view(torch.bool).view((1,) + sub.shape)
        if tail + 4 * sub.itemsize <= store.numel():
            dst = store[tail:tail + 4 * sub.itemsize].view(torch.float32).view(src.shape)
            out[key] = dst.copy_(src)
            tail += 4 * sub.itemsize
        else:
            out[key] = src.float()
    sub, start = dtype.fields["meta"][0], off + dtype.fields["meta"][1]
    return out, json.loads(buf[start:start + sub.itemsize].numpy().tobytes().decode())


class OnTheFlyPairs(IterableDataset):
    """Simulates and renders samples while iterating. With W workers (x R ranks) shard k takes a
    contiguous slice of the sequences (of the samples when sequences are fewer than shards; see
    `shard_keys`), so each sample is yielded exactly once per epoch; a worker simulates only the
    sequences its slice touches, once each.

    keys: (sequence seed, frame, camera) in sequence order. factory: PairFactory. paired: A and B of
    one sample, else B is the target of `unpaired_partners` (another frame and camera). shuffle:
    reorder sequences and samples within them by (seed, epoch); the sample contents never change.
    temporal: yield `with_next` items of the (t, t+1) key pairs of `temporal_keys(keys)` instead
    (paired only; each inner frame is rendered for both of its pairs, twice an epoch).
    """

    def __init__(self, keys: list[Key], factory: PairFactory, paired: bool = True, shuffle: bool = False,
                 seed: int = 0, temporal: bool = False):
        self.keys, self.factory, self.paired, self.shuffle, self.seed = list(keys), factory, paired, shuffle, seed
        if temporal and not paired:
            raise ValueError("temporal pairs need paired samples (B the target of A's own frame)")
        self.temporal = temporal
        # what an epoch yields: sample keys, or (t, t+1) key pairs
        self.units = temporal_keys(self.keys) if temporal else self.keys
        self.partners = None if paired else unpaired_partners(self.keys, seed)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.units)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def shard_keys(self, shard: int, num_shards: int) -> list:
        """The keys (temporal: key pairs) shard `shard` of `num_shards` yields: whole sequences (a
        contiguous range of them) when there are at least as many sequences as shards, so no sequence
        is simulated twice; otherwise a contiguous range of samples (pairs)."""
        seq = (lambda u: u[0][0]) if self.temporal else (lambda u: u[0])  # noqa: E731
        units = self.units
        seqs = list(dict.fromkeys(seq(u) for u in units))
        if len(seqs) >= num_shards:
            own = {seqs[i] for i in shard_range(len(seqs), shard, num_shards)}
            mine = [u for u in units if seq(u) in own]
        else:
            mine = [units[i] for i in shard_range(len(units), shard, num_shards)]
        if not self.shuffle:
            return mine
        rng = np.random.default_rng([self.seed, self.epoch, shard, 0x5F1])
        groups: dict[int, list] = defaultdict(list)
        for u in mine:
            groups[seq(u)].append(u)
        seqs = list(groups)
        out = []
        for i in rng.permutation(len(seqs)):
            g = groups[seqs[i]]
            out.extend(g[j] for j in rng.permutation(len(g)))
        return out

    def __iter__(self):
        shard, n = worker_shard()
        f = self.factory
        for k in self.shard_keys(shard, n):
            if self.temporal:
                yield with_next(to_tensors(f.render(k[0])), to_tensors(f.render(k[1])))
                continue
            a = f.render(k)
            if self.paired:
                yield to_tensors(a)
            else:
                yield to_tensors(a, f.render(self.partners[k]))


class CachedPairs(Dataset):
    """Map-style dataset over cached samples. Every read is checked against the manifest length and
    crc32 (`PairCache.read_bytes`), and items are views of the read buffer (no copy); a corrupt
    sample is re-rendered with `factory` (when given; the result must match the manifest) or raised
    as CorruptSample, never served."""

    def __init__(self, keys: list[Key], cache: PairCache, paired: bool = True,
                 factory: PairFactory | None = None, seed: int = 0, verify: bool = True):
        self.keys, self.cache, self.paired, self.factory, self.verify = list(keys), cache, paired, factory, verify
        self.partners = None if paired else unpaired_partners(self.keys, seed)
        self.repaired: list[str] = []

    def __len__(self) -> int:
        return len(self.keys)

    def _read(self, key: Key) -> Pair:
        name = sample_key(*key)
        try:
            return self.cache.read(name, verify=self.verify)
        except CorruptSample:
            if self.factory is None:
                raise
            pair = self.factory.render(key)
            self.cache.write(name, pair)  # raises if the re-render disagrees with the manifest
            self.repaired.append(name)
            return pair

    def _read_tensors(self, key: Key) -> tuple[dict[str, torch.Tensor], dict]:
        """Item tensors and meta of `key` built in the read buffer itself (shared memory inside a
        DataLoader worker, so sending them to the main process copies nothing); equal, bit for bit,
        to `to_tensors(self._read(key))`."""
        held: list[torch.Tensor] = []
        shared = get_worker_info() is not None

        def alloc(n: int) -> np.ndarray:
            # float masks (8 bytes a pixel) take at most a third of a record with two float images
            total = -(-n // 64) * 64 + n // 2 + 64
            held.append(_shared_empty(total) if shared else torch.empty(total, dtype=torch.uint8))
            return held[-1][:n].numpy()

        try:
            data = self.cache.read_bytes(sample_key(*key), self.verify, "crc32", alloc=alloc)
        except CorruptSample:
            if self.factory is None:
                raise
            data = None
        if isinstance(data, np.ndarray):  # the whole file landed in held[0] (not a short read)
            got = _sample_tensors(held[0], len(data))
            if got is not None:
                return got
            t = to_tensors(decode_sample(data))  # compressed, with a mesh mask or background (checked)
            return t, t["meta"]["A"]
        t = to_tensors(self._read(key))  # a repair (or a short read with verify off: raises)
        return t, t["meta"]["A"]

    def __getitem__(self, i: int) -> dict[str, Any]:
        key = self.keys[i]
        a, ma = self._read_tensors(key)
        b, mb = (a, ma) if self.paired else self._read_tensors(self.partners[key])
        return {"A": a["A"], "B": b["B"], "mask": b["mask"], "mask_A": a["mask_A"],
                "meta": {"A": ma, "B": mb}}


class TemporalPairs(Dataset):
    """Consecutive frames of one camera path read from a paired `CachedPairs` (the same cached
    samples, nothing rendered twice): item n is `with_next(base[t], base[t + 1])` for the n-th key
    pair of `temporal_keys(base.keys)`, so an epoch sees every (t, t+1) pair once.
    A/B/mask/mask_A: frame t as in `to_tensors`; A_next/B_next/mask_next/mask_A_next: frame t+1."""

    def __init__(self, base: CachedPairs):
        if not base.paired:
            raise ValueError("temporal pairs need paired samples (B the target of A's own frame); "
                             "got an unpaired CachedPairs")
        self.base = base
        index = {k: i for i, k in enumerate(base.keys)}
        self.pairs = [(index[a], index[b]) for a, b in temporal_keys(base.keys)]  # (t, t+1) item indices
        if not self.pairs:
            raise ValueError(f"temporal pairs need >= 2 consecutive frames of one sequence and camera; "
                             f"the {len(base.keys)} keys hold none")

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, n: int) -> dict[str, Any]:
        t, t1 = self.pairs[n]
        return with_next(self.base[t], self.base[t1])


class EpochLoader(DataLoader):
    """DataLoader that tells an iterable dataset its epoch before each pass (shuffle order)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._epochs_started = 0

    def __iter__(self):
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(self._epochs_started)
        self._epochs_started += 1
        return super().__iter__()
