# LightningDataModule of fluid image pairs: train/val split by simulation sequence (seed), samples
# rendered on the fly or read from the checksummed cache (optionally as consecutive frames of one camera
# path), plus the named held-out test sequences.
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch.utils.data import BatchSampler, DataLoader, Dataset, RandomSampler, SequentialSampler

from fluidgan import validate as v
from fluidgan.checkpoints import find_unplain, to_plain
from fluidgan.data.cache import CacheError, PairCache
from fluidgan.data.datasets import (
    NEXT,
    CachedPairs,
    EpochLoader,
    OnTheFlyPairs,
    TemporalPairs,
    collate_pairs,
    join_next,
    split_next,
    to_tensors,
)
from fluidgan.data.fill import fill_cache
from fluidgan.data.pairs import PairSettings, Renderers, sample_key
from fluidgan.data.source import PairFactory, SceneSource, cache_config, sample_keys, scene_config
from fluidgan.data.testsets import TESTSET_SEED_BASE, TESTSETS, make_testset
from fluidgan.render.camera import Camera
from fluidgan.render.environment_input import DEFAULT_IOR, environment_channels_for
from fluidgan.render.environments import named_environment
from fluidgan.render.shading import environment_background

MODES = ("on_the_fly", "cached")


class _PairList(Dataset):
    def __init__(self, pairs):
        self.pairs = pairs

    def __len__(self):
        return len(self.pairs)

    def __getitem__(self, i):
        return to_tensors(self.pairs[i])


class ResidentPairs(Dataset):
    """Every item of `ds` stacked once into device tensors; indexed by a list of item indices it
    returns the whole batch (gathered on the device, no worker, no host copy per step). Used with a
    BatchSampler and batch_size=None (`resident_loader`). A `TemporalPairs` is held as its samples,
    each once, and its items are gathered as (t, t+1) index pairs."""

    KEYS = ("A", "B", "mask", "mask_A")

    def __init__(self, ds: Dataset, device: torch.device | str):
        self.pairs = ds.pairs if isinstance(ds, TemporalPairs) else None  # [(t, t+1)] sample indices
        ds = ds.base if isinstance(ds, TemporalPairs) else ds
        items = [ds[i] for i in range(len(ds))]
        self.tensors = {k: torch.stack([it[k] for it in items]).to(device) for k in self.KEYS}
        self.meta = [it["meta"] for it in items]

    def __len__(self) -> int:
        return len(self.meta) if self.pairs is None else len(self.pairs)

    def _gather(self, idx: list[int]) -> dict[str, Any]:
        i = torch.as_tensor(idx, device=self.tensors["A"].device)
        return {**{k: v.index_select(0, i) for k, v in self.tensors.items()},
                "meta": [self.meta[j] for j in idx]}

    def __getitem__(self, idx: list[int]) -> dict[str, Any]:
        if self.pairs is None:
            return self._gather(idx)
        return join_next(self._gather([self.pairs[n][0] for n in idx]),
                         self._gather([self.pairs[n][1] for n in idx]))


def resident_loader(ds: ResidentPairs, batch_size: int, shuffle: bool, seed: int) -> DataLoader:
    """Batches of a ResidentPairs: a (seeded) permutation per epoch, the last batch may be short."""
    sampler = (RandomSampler(range(len(ds)), generator=torch.Generator().manual_seed(seed))
               if shuffle else SequentialSampler(range(len(ds))))
    return DataLoader(ds, sampler=BatchSampler(sampler, batch_size, drop_last=False),
                      batch_size=None, num_workers=0, collate_fn=lambda b: b)


class FluidPairDataModule(L.LightningDataModule):
    """Batches {"A": (B,3,H,W) impostor in [-1,1], "B": (B,3,H,W) target in [-1,1], "mask": (B,1,H,W)
    target coverage, "mask_A": (B,1,H,W) impostor coverage, "meta": list of {"A": ..., "B": ...}}.

    | parameter           | meaning                                                                 |
    |---------------------|-------------------------------------------------------------------------|
    | scene               | scene name, conf/scene mapping (`_target_`) or generator instance       |
    | target              | "normals" / "raytrace" or a conf/target mapping                          |
    | resolution          | int (square) or [width, height] in pixels                                |
    | mode                | "on_the_fly" (render while training) or "cached" (read the cache)       |
    | paired              | True: Pix2Pix pairs; False: CycleGAN, B from another frame and camera   |
    | num_sequences       | training sequences, seeds seed .. seed+num_sequences-1                  |
    | val_sequences       | validation sequences, the next seeds (split by sequence, never by frame)|
    | frames_per_sequence | frames taken from each sequence (None: the generator's num_frames)      |
    | cameras_per_frame   | random cameras per frame                                                |
    | device              | simulation/render device; "cuda:N" renders in the main process          |
    | cache_dir           | cache root (samples and frame .npz); used by both modes for frames      |
    | compresslevel       | 0: raw samples (fast reads); 1..9: zlib (~9x smaller, ~3x slower reads) |
    | testsets            | names from fluidgan.data.testsets.TESTSETS for test_dataloader          |
    | preload             | cached mode: hold every train/val sample in device memory (the training |
    |                     | device; no loader workers, no per-step host copies)                     |
    | background_input    | append the environment seen along each pixel's primary ray (display    |
    |                     | sRGB mapped to [-1,1], `fluidgan.render.shading.environment_background`)|
    |                     | to A as channels 4-6: the ray-trace network then need not guess the     |
    |                     | background of a fixed environment; set the model's in_channels to 6     |
    | background_meshes   | with background_input, on a scene with meshes: the background channels |
    |                     | are the scene without its fluid, the meshes shaded by the ray tracer   |
    |                     | over the environment (`fluidgan.render.background`), rendered with each |
    |                     | pair and cached with it (its own cache address); what a fluid-only     |
    |                     | network composites over on a mesh scene (raytrace targets)              |
    | environment_input   | append 6 channels (raytrace targets): the sample's environment along the |
    |                     | reflected and refracted directions of the impostor normals, display sRGB |
    |                     | mapped to [-1,1] (`fluidgan.render.environment_input`), after the        |
    |                     | background channels; in_channels 3 (+3 background) + 6                   |
    | input_transform     | a batch -> batch callable (or its Hydra mapping with `_target_`) run on |
    |                     | the device after transfer, e.g. fluidgan.chain.ChainedInput (T2 input:  |
    |                     | a trained T1 generator's output, shaded; target: the shaded target)     |
    | camera_path         | camera c of a sequence is one path, a slow orbit (PairSettings)         |
    | orbit_deg_per_frame | the path's azimuth step per frame in degrees (0: a fixed camera)        |
    | temporal_pairs      | training batches hold frames t and t+1 of one camera path (needs paired |
    |                     | and camera_path): A/B/mask/mask_A plus A_next/B_next/mask_next/         |
    |                     | mask_A_next, meta with A_next/B_next; cached mode reads the same cached |
    |                     | samples (each once in preload); validation stays single frames          |
    """

    def __init__(self, scene: Any, target: Any = "normals", resolution: Any = 64, mode: str = "cached",
                 paired: bool = True, num_sequences: int = 4, val_sequences: int = 1,
                 frames_per_sequence: int | None = None, cameras_per_frame: int = 1, seed: int = 0,
                 batch_size: int = 1, num_workers: int = 0, device: str = "cpu",
                 cache_dir: str | Path | None = "cache", input: dict | None = None,
                 camera: dict | None = None, testsets: Sequence[str] = (), testset_frames: int | None = 16,
                 shuffle: bool = True, verify: bool = True, generate_missing: bool = True,
                 pin_memory: bool = False, renderers: Renderers | None = None, progress: bool = False,
                 compresslevel: int = 0, preload: bool = False, background_input: bool = False,
                 input_transform: Any = None, camera_path: bool = False, orbit_deg_per_frame: float = 0.0,
                 temporal_pairs: bool = False, environment_input: bool = False,
                 background_meshes: bool = False):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == "cached" and cache_dir is None:
            raise ValueError("mode='cached' needs a cache_dir")
        if str(device).startswith("cuda") and mode == "on_the_fly" and num_workers > 0:
            raise ValueError(f"on-the-fly generation on {device} runs in the main process (no CUDA "
                             f"context in forked workers): set num_workers=0, got {num_workers}")
        # every setting typed and in range before any work, named as in conf/data (data.<key>)
        batch_size = v.integer(batch_size, "data.batch_size", ge=1)
        num_workers = v.integer(num_workers, "data.num_workers", ge=0)
        num_sequences = v.integer(num_sequences, "data.num_sequences", ge=1)
        val_sequences = v.integer(val_sequences, "data.val_sequences", ge=0)
        frames_per_sequence = v.integer(frames_per_sequence, "data.frames_per_sequence", ge=1, none=True)
        cameras_per_frame = v.integer(cameras_per_frame, "data.cameras_per_frame", ge=1)
        seed = v.integer(seed, "data.seed", ge=0)
        testset_frames = v.integer(testset_frames, "data.testset_frames", ge=1, none=True)
        compresslevel = v.integer(compresslevel, "data.compresslevel", ge=0, le=9)
        for name, flag in (("paired", paired), ("shuffle", shuffle), ("verify", verify),
                           ("generate_missing", generate_missing), ("pin_memory", pin_memory),
                           ("progress", progress), ("preload", preload),
                           ("background_input", background_input), ("camera_path", camera_path),
                           ("temporal_pairs", temporal_pairs), ("environment_input", environment_input),
                           ("background_meshes", background_meshes)):
            v.boolean(flag, f"data.{name}")
        if temporal_pairs and not (camera_path and paired):
            raise v.ConfigError(f"data.temporal_pairs=true pairs frames t and t+1 of one camera path with "
                                f"their own targets: it needs data.camera_path=true and data.paired=true, "
                                f"got camera_path={camera_path}, paired={paired}")
        testsets = v.choices(testsets, "data.testsets", sorted(TESTSETS))
        # a complete cache read without generating needs no render device (a GPU config on a CPU host)
        v.device(str(device), "data.device", present=mode == "on_the_fly" or bool(generate_missing))
        if seed < 0 or seed + num_sequences + val_sequences > TESTSET_SEED_BASE:
            raise ValueError(f"train/val sequence seeds must stay in [0, {TESTSET_SEED_BASE}) (test sets "
                             f"own the rest), got seed={seed} with {num_sequences + val_sequences} sequences")
        self.save_hyperparameters(ignore=["renderers"], logger=False)
        self._plain_hparams()
        self.scene, self.mode, self.paired, self.device = scene, mode, paired, device
        self._check_background_meshes(background_meshes, background_input, input_transform)
        self.settings = PairSettings.from_config(target, resolution, input, camera, camera_path,
                                                 orbit_deg_per_frame, background_meshes)
        self.temporal_pairs = temporal_pairs
        self.batch_size, self.num_workers, self.pin_memory = batch_size, num_workers, pin_memory
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.compresslevel = compresslevel
        self.renderers, self.shuffle, self.verify, self.seed = renderers, shuffle, verify, seed
        self.generate_missing, self.progress = generate_missing, progress
        self.testsets, self.target_cfg = list(testsets), target
        self.input_cfg = input
        self.preload, self.background_input = bool(preload), bool(background_input)
        if preload and mode != "cached":
            raise ValueError(f"preload=true holds cached samples in device memory; it needs "
                             f"mode='cached', got mode={mode!r}")
        self.input_transform = self._batch_transform(input_transform)
        self.environment_input = bool(environment_input)
        self._check_environment_input()
        self._env_images: dict = {}  # environment maps on the training device (environment_channels_for)
        self.source = SceneSource(scene, frames_per_sequence,
                                  frame_cache_dir=self.cache_dir / "frames" if self.cache_dir else None,
                                  device=device)
        gen = self.source.generator  # built now: a bad scene parameter fails before any work
        self.testset_frames = testset_frames or int(gen.num_frames)  # None: the scene's num_frames
        fps = frames_per_sequence or self.source.num_frames
        self.train_keys = sample_keys(range(seed, seed + num_sequences), fps, cameras_per_frame)
        self.val_keys = sample_keys(range(seed + num_sequences, seed + num_sequences + val_sequences),
                                    fps, cameras_per_frame) if val_sequences else []
        self._cache: PairCache | None = None
        self.train_set = self.val_set = None

    def _plain_hparams(self) -> None:
        """Checkpoints hold plain containers only (torch.load(weights_only=True) reads them): Hydra's
        omegaconf nodes become dicts / lists, paths str, a generator instance its scene_config, and
        any other object (e.g. a callable input_transform) the name of its class."""
        for k, val in list(self.hparams.items()):
            val = scene_config(val) if k == "scene" and hasattr(val, "frames") else to_plain(val)
            self.hparams[k] = (val if find_unplain(val) is None
                               else f"<{type(val).__module__}.{type(val).__qualname__}>")

    @staticmethod
    def _check_background_meshes(background_meshes: bool, background_input: bool, input_transform) -> None:
        """background_meshes replaces the background channels (background_input) and is stored in A with
        each sample, which an input_transform would rebuild."""
        if background_meshes and not background_input:
            raise v.ConfigError("data.background_meshes=true makes the background channels the scene without "
                                "its fluid (meshes and environment): it needs data.background_input=true")
        if background_meshes and input_transform is not None:
            raise v.ConfigError("data.background_meshes=true stores the background channels in A with each "
                                "sample: it cannot follow data.input_transform (which rebuilds A)")

    def _check_environment_input(self) -> None:
        """environment_input computes its channels from the impostor and the target's environment:
        it needs a raytrace target and the impostor as A (no input_transform)."""
        if not self.environment_input:
            return
        if self.settings.target != "raytrace":
            raise v.ConfigError(f"data.environment_input=true looks up the ray-traced target's environment: "
                                f"it needs target=raytrace, got {self.settings.target!r}")
        if self.input_transform is not None:
            raise v.ConfigError("data.environment_input=true reads the impostor normals of A: it cannot "
                                "follow data.input_transform (A is then no impostor)")
        ior = self.settings.options.get("ior", DEFAULT_IOR)
        if not ior > 1.0:  # else each batch fails in environment_channels, after the data was made
            raise v.ConfigError(f"data.environment_input=true refracts from air into the fluid: it needs "
                                f"target.ior > 1, got {ior!r}")

    @staticmethod
    def _batch_transform(input_transform: Any):
        """`input_transform` as a callable (a Hydra mapping instantiated), or None."""
        if isinstance(input_transform, Mapping) or OmegaConf.is_config(input_transform):
            input_transform = instantiate(input_transform, _convert_="all")
        if input_transform is not None and not callable(input_transform):
            raise TypeError(f"input_transform must be a batch -> batch callable or a Hydra mapping "
                            f"with _target_, got {type(input_transform).__name__}")
        return input_transform

    @property
    def cache(self) -> PairCache:
        if self._cache is None:
            self._cache = PairCache(self.cache_dir, cache_config(self.scene, self.settings),
                                    compresslevel=self.compresslevel)
        return self._cache

    def factory(self) -> PairFactory:
        chash = self.cache.hash if self.cache_dir is not None else ""
        return PairFactory(self.source, self.settings, chash, self.renderers, self.device)

    def prepare_data(self) -> None:
        """Cached mode: render what the cache lacks (main process, on `device`) and repair corrupt
        samples; on-the-fly mode: nothing."""
        if self.mode == "cached" and self.generate_missing:
            fill_cache(self.cache, self.factory(), self.train_keys + self.val_keys, writer="datamodule",
                       progress=self.progress, verify=self.verify)

    def setup(self, stage: str | None = None) -> None:
        f = self.factory()
        if self.mode == "on_the_fly":
            self.train_set = OnTheFlyPairs(self.train_keys, f, self.paired, self.shuffle, self.seed,
                                           self.temporal_pairs)
            # validation is always paired: its metrics compare an output with the target of the same input
            self.val_set = OnTheFlyPairs(self.val_keys, f, True, False, self.seed + 1)
            return
        m = self.cache.manifest(refresh=True)
        missing = [sample_key(*k) for k in self.train_keys + self.val_keys if sample_key(*k) not in m]
        if missing:
            raise CacheError(f"cache {self.cache.path} lacks {len(missing)} of "
                             f"{len(self.train_keys) + len(self.val_keys)} samples (first: {missing[0]}); "
                             "run python -m fluidgan.generate with the same settings or set "
                             "generate_missing=true")
        # a CUDA re-render cannot run in forked workers: there a corrupt sample is raised, not repaired
        # (prepare_data has already checked every checksum in the main process)
        repair = None if str(self.device).startswith("cuda") and self.num_workers > 0 else f
        self.train_set = CachedPairs(self.train_keys, self.cache, self.paired, repair, self.seed, self.verify)
        if self.temporal_pairs:
            self.train_set = TemporalPairs(self.train_set)
        self.val_set = CachedPairs(self.val_keys, self.cache, True, repair, self.seed + 1, self.verify)  # paired
        if self.preload:
            device = self.trainer.strategy.root_device if self.trainer is not None else "cpu"
            self.train_set = ResidentPairs(self.train_set, device)
            self.val_set = ResidentPairs(self.val_set, device)

    def transfer_batch_to_device(self, batch, device, dataloader_idx: int):
        return self.condition(super().transfer_batch_to_device(batch, device, dataloader_idx))

    def condition(self, batch: dict) -> dict:
        """The network's view of a batch on its device: `input_transform` (e.g. the chained T1
        pass), then the background channels appended to A (`background_input`; with
        `background_meshes` the samples carry them as A's last channels already). compare and the
        real-time renderer apply the same steps to their inputs. A temporal batch's frame t+1
        (A_next, B_next, ...) gets the same steps as its frame t."""
        if "A" + NEXT in batch:
            return join_next(*(self._condition(half) for half in split_next(batch)))
        return self._condition(batch)

    def _condition(self, batch: dict) -> dict:
        if self.input_transform is not None:
            batch = self.input_transform(batch)
        if self.background_input and not self.settings.mesh_background:  # (mesh background: in A already)
            A = batch["A"]
            cams = [Camera.from_dict(m["A"]["camera"]) for m in batch["meta"]]
            bg = environment_background(cams, A.shape[0], A.shape[2], A.shape[3],
                                        exposure=float(self.settings.options.get("exposure", 1.0)),
                                        device=A.device)
            batch = {**batch, "A": torch.cat([A, bg.to(A.dtype) * 2.0 - 1.0], 1)}  # (B,6,H,W)
        if self.environment_input:
            batch = {**batch, "A": torch.cat([batch["A"], self.environment_channels(batch)], 1)}
        return batch

    def environment_channels(self, batch: dict) -> torch.Tensor:
        """The environment channels (B,6,H,W) in [-1,1] of a batch: each sample's environment (its
        meta's "environment", else the target's one), camera and impostor (A's first 3 channels)."""
        A = batch["A"]
        cams = [Camera.from_dict(m["A"]["camera"]) for m in batch["meta"]]
        one = self.settings.environments[0]
        envs = [named_environment(m["A"].get("environment", one)) for m in batch["meta"]]
        o = self.settings.options
        ch = environment_channels_for((A[:, :3].float() + 1.0) * 0.5, cams, envs,
                                      float(o.get("ior", DEFAULT_IOR)), float(o.get("exposure", 1.0)),
                                      self._env_images)
        return ch.to(A.dtype) * 2.0 - 1.0

    def _loader(self, ds, shuffle: bool) -> DataLoader:
        if isinstance(ds, ResidentPairs):
            return resident_loader(ds, self.batch_size, shuffle, self.seed)
        kw = dict(batch_size=self.batch_size, num_workers=self.num_workers, collate_fn=collate_pairs,
                  pin_memory=self.pin_memory)
        if isinstance(ds, OnTheFlyPairs):
            return EpochLoader(ds, **kw)
        # cached reads: workers stay up between epochs (no re-fork, page cache and layouts stay warm)
        return DataLoader(ds, shuffle=shuffle, persistent_workers=self.num_workers > 0, **kw)

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, self.shuffle)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, False)

    def test_dataloader(self) -> list[DataLoader]:
        """One loader per named held-out test set (generated on demand, cached under cache_dir)."""
        if not self.testsets:
            raise ValueError("no test sets configured: set testsets=[consecutive, zoom]")
        gen = self.source.generator
        if self.testset_frames > gen.num_frames:
            raise v.ConfigError(f"data.testset_frames={self.testset_frames} is more than the "
                                f"{gen.num_frames} frames of scene {gen.name!r}: lower it or set "
                                f"data.scene.num_frames")
        loaders = []
        for name in self.testsets:
            pairs = make_testset(name, self.scene, self.testset_frames,
                                 [self.settings.width, self.settings.height], self.target_cfg,
                                 input=self.input_cfg, background_meshes=self.settings.mesh_background,
                                 renderers=self.renderers, device=self.device, cache_dir=self.cache_dir)
            loaders.append(DataLoader(_PairList(pairs), batch_size=self.batch_size, shuffle=False,
                                      collate_fn=collate_pairs))
        return loaders
