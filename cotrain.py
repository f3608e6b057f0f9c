"""Co-training: learn a mobile manipulation policy from a mobile task's episodes mixed with static ALOHA data.

Each training sample comes from the static data with probability --static-prob (0.5 in the paper, 0 for no
co-training) and otherwise from the mobile task, uniformly over the timesteps of the chosen pool. Static
data get base action [0, 0]; every action is normalized with the mobile data's statistics alone; cameras
the mobile data lacks (static ALOHA's cam_low) are dropped; validation uses held-out mobile episodes only.

    python cotrain.py --mobile data/mobile_handover --static data/static --policy act --preset cpu \\
        --steps 2000 --out runs/handover
    python cotrain.py ... --pretrain-steps 1000     # static data only first, then mobile only (Table 4)
    python cotrain.py ... --resume                  # continue runs/NAME/policy_last.ckpt
    torchrun --nproc_per_node 2 cotrain.py ...      # data-parallel (gloo on CPU, nccl on GPU)

Training counts steps (--epochs converts passes over the data into steps). The checkpoint holds the policy
kind, its config, the weights, the normalization stats and the camera names (and, for --resume, the
optimizer, the step and the RNG), as plain tensors and containers that `torch.load(weights_only=True)` reads.
"""

from __future__ import annotations

import argparse
import ctypes
import dataclasses
import functools
import json
import math
import os
import shlex
import signal
import sys
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

import cli
from act import ACT, BACKBONE_NORMS, ACTConfig, make_config
from diffusion import PREDICTIONS, DiffusionConfig, DiffusionPolicy
from diffusion import make_config as make_diffusion_config
from episodes import Episode, EpisodeError, counted, find_episodes
from vinn import VINN, VINNConfig, chunk_targets
from vinn import make_config as make_vinn_config

# kind -> (model class, config class, config from a preset name); a new policy is one file and one line here
POLICIES = {"act": (ACT, ACTConfig, make_config),
            "diffusion": (DiffusionPolicy, DiffusionConfig, make_diffusion_config),
            "vinn": (VINN, VINNConfig, make_vinn_config)}


@dataclass
class TrainConfig:
    mobile: list[str] = field(default_factory=list)   # episode folders of the mobile task
    static: list[str] = field(default_factory=list)   # static ALOHA episode folders to co-train with
    static_prob: float = 0.5        # probability that a sample comes from the static data (0: no co-training)
    pretrain_steps: int = 0         # if > 0: this many steps on static data only, then --steps on mobile only
    policy: str = "act"             # policy kind
    preset: str = "cpu"             # model preset: paper, cpu or tiny
    steps: int = 2000               # optimizer steps (after pretraining)
    epochs: float = 0.0             # if > 0: replaces --steps with this many passes over the training samples (the
                                    # mobile training steps, plus the static data's when it is drawn from after
                                    # pretraining); the paper trains VINN's BYOL for 100
    batch_size: int | None = None   # samples per step and process (default: the preset's)
    lr: float | None = None         # learning rate (default: the preset's)
    lr_backbone: float | None = None  # backbone learning rate (default: the preset's)
    lr_schedule: str = "constant"   # constant, or cosine: linear warm-up, then cosine decay to 0 at the last step
    warmup_steps: int = 500         # cosine: steps of linear warm-up from 0
    shared_backbone: bool = False   # one ResNet18 for all cameras instead of one per camera (faster on a CPU)
    backbone_norm: str | None = None  # frozen_bn or group_norm in the backbone (default: the preset's)
    backbone_width: int | None = None  # ResNet18's first-stage channels, 64 as torchvision's (ImageNet weights
                                       # need it); a narrower one is faster on a CPU (default: the preset's)
    dec_layers: int | None = None   # ACT's decoder layers (default: the preset's); the reference code's action head
                                    # reads the first of its 7, so 1 is the depth that code trains
    prediction: str | None = None   # what Diffusion Policy's U-Net predicts: epsilon (the noise, as the paper) or
                                    # sample (the clean chunk) (default: the preset's)
    static_range: str = "widen"     # co-trained min-max policies (Diffusion): widen, their [-1, 1] action range over
                                    # the static actions too; or clip, the mobile task's range, the static targets
                                    # clipped into it (an ablation: the mobile task's resolution kept)
    image_size: tuple[int, int] | None = None  # policy input (H, W); default: the mobile data's size
    cameras: list[str] | None = None  # cameras the policy sees, in this order; default: all of the mobile data's
    augment: bool | None = None     # random 95% crop, rotation within 5 degrees and colour jitter, shared by all
                                    # cameras; unset: the policy's habit (Diffusion yes, as the paper; ACT no)
    qpos_noise: float = 0.0         # std of Gaussian noise on the training qpos input (rad; grippers 0..1)
    base_smoothing: int = 5         # window (odd) of the moving average over real episodes' measured base velocity
                                    # before it becomes a label and enters the stats (1: off); sim labels untouched
    train_ratio: float = 0.9        # share of mobile episodes used for training; the rest validate (1: none)
    val_every: int = 200            # steps between validations (and checkpoints)
    val_batches: int = 8            # batches per validation
    backbone_weights: str | None = None  # local torchvision-format resnet18 state dict to start from
    workers: int = 2                # data-loading worker processes (0: load in the training process)
    device: str = "auto"            # auto, cpu, cuda or mps
    precision: str = "auto"         # bf16 (autocast of the forward pass) or fp32; auto: bf16 where the hardware
                                    # computes it natively (a CUDA GPU with bf16, a CPU with AVX512-BF16 or AMX)
    seed: int = 0                   # seeds the split, the samples, the weights and dropout
    out: str = "runs/act"           # run folder: checkpoints, log.jsonl, curves.png, config.json
    resume: bool = False            # continue from <out>/policy_last.ckpt (to --steps, which must be beyond its step)
    overwrite: bool = False         # replace an earlier run's checkpoints and log in --out (without it or --resume,
                                    # a run folder that holds them is refused)


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged or of another kind; the message names the file."""


# ----------------------------------------------------------------------------------------------------------------
# Data: episodes, pools, the co-training mixture

class EpisodeSet:
    """The episodes of some folders: numeric arrays in memory, images read from the files on demand.

    Files are opened lazily in each process (h5py handles do not survive a fork) and kept open, so a data
    worker never reopens a file per sample.
    """

    def __init__(self, dirs: list[str], cameras: tuple[str, ...] | None = None, base_smoothing: int = 1):
        check_smoothing(base_smoothing)
        self.paths, self.partial = [], []
        self.qpos, self.action, self.seeds, self.tasks, self.park_errors = [], [], [], [], []
        self.codecs: set[str] = set()  # how the frames are stored: raw, jpeg or png
        for path in find_episodes(dirs):
            with Episode(path) as ep:
                if ep.attrs.get("partial"):  # cut short by a hardware fault (teleop.py): not a demonstration
                    self.partial.append(path)
                    continue
                self.paths.append(path)
                if cameras is None:
                    cameras = tuple(c for c in ep.camera_names if c != "cam_low")
                missing = [c for c in cameras if c not in ep.camera_names]
                if missing:
                    raise EpisodeError(f"{path}: lacks camera(s) {missing}; training uses {list(cameras)}")
                self.qpos.append(ep.qpos)
                action = ep.action
                if not ep.sim and base_smoothing > 1:  # a robot's measured base velocity: odometry noise
                    action = action.copy()
                    action[:, 14:] = smooth_base(action[:, 14:], base_smoothing)
                self.action.append(action)
                self.seeds.append(ep.attrs.get("seed"))
                self.codecs.add(str(ep.attrs.get("image_codec", "jpeg")) if ep.compressed else "raw")
                self.tasks.append(ep.attrs.get("task"))
                # sim, mobile task: how far off square the expert's arms started reaching, at most: its
                # parking-error bound, widened by the push off its stop where there was one
                bound, push = ep.attrs.get("park_error"), ep.attrs.get("park_push", (0.0, 0.0, 0.0))
                self.park_errors.append(None if bound is None else
                                        tuple(float(b) + float(p) for b, p in zip(bound, push, strict=True)))
        if self.partial:
            print(f"skipping {counted(len(self.partial), 'partial episode')} (cut short by a fault): "
                  + ", ".join(str(p) for p in self.partial), file=sys.stderr)
        if not self.paths:
            raise EpisodeError(f"{', '.join(map(str, dirs))}: every episode is partial; nothing to train on")
        self.cameras = cameras
        self.lengths = np.array([len(q) for q in self.qpos])
        self._open: tuple[int, dict[int, Episode]] = (-1, {})

    def __len__(self) -> int:
        return len(self.paths)

    def images(self, i: int, t: int) -> list[np.ndarray]:
        pid, files = self._open
        if pid != os.getpid():
            files = {}
            self._open = (os.getpid(), files)
        if i not in files:
            files[i] = Episode(self.paths[i], self.cameras)
        return [files[i].image(cam, t) for cam in self.cameras]

    def __getstate__(self) -> dict:  # worker processes open their own files
        return {**self.__dict__, "_open": (-1, {})}


def check_smoothing(window: int) -> None:
    if not (isinstance(window, int) and window >= 1 and window % 2 == 1):
        raise ValueError(f"--base-smoothing must be an odd window of at least 1 step (1: off), got {window!r}")


def smooth_base(base: np.ndarray, window: int) -> np.ndarray:
    """A centred moving average of each column over `window` steps. Near the ends it averages the steps that
    exist, so an episode that starts or stops moving keeps its true speed there (zero padding would halve it)."""
    check_smoothing(window)
    T, half = len(base), window // 2
    c = np.concatenate([np.zeros((1, base.shape[1])), np.cumsum(base, axis=0, dtype=np.float64)])
    lo, hi = np.clip(np.arange(T) - half, 0, T), np.clip(np.arange(T) + half + 1, 0, T)
    return ((c[hi] - c[lo]) / (hi - lo)[:, None]).astype(base.dtype)


@dataclass
class Pool:
    """Some episodes of a set, sampled uniformly over their timesteps."""
    data: EpisodeSet
    episodes: np.ndarray

    def __post_init__(self):
        self.ends = np.cumsum(self.data.lengths[self.episodes])

    @property
    def steps(self) -> int:
        return int(self.ends[-1]) if len(self.episodes) else 0

    def locate(self, u: int) -> tuple[int, int]:
        """Global timestep u in [0, steps) -> (episode index in the set, t)."""
        k = int(np.searchsorted(self.ends, u, side="right"))
        return int(self.episodes[k]), int(u - (self.ends[k] - self.data.lengths[self.episodes[k]]))


STATIC_RANGES = ("widen", "clip")  # --static-range: how a co-trained min-max policy's range meets the static actions
ACTION_RANGE_MARGIN = 1e-4  # Diffusion's action_min and action_max lie this far outside the actions (as the reference)


def norm_stats(data: EpisodeSet) -> dict[str, np.ndarray]:
    """Mean and std of qpos and action over every timestep, std floored at 0.01; min and max for diffusion."""
    q, a = np.concatenate(data.qpos), np.concatenate(data.action)
    return {"qpos_mean": q.mean(0), "qpos_std": np.maximum(q.std(0, ddof=1), 1e-2),
            "action_mean": a.mean(0), "action_std": np.maximum(a.std(0, ddof=1), 1e-2),
            "action_min": a.min(0) - ACTION_RANGE_MARGIN, "action_max": a.max(0) + ACTION_RANGE_MARGIN}


def widen_action_range(stats: dict[str, np.ndarray], static: EpisodeSet) -> dict[str, np.ndarray]:
    """The stats with action_min and action_max over the static actions too (their base 0, as the mixture
    trains them). Diffusion's targets must lie in [-1, 1]: from the mobile task's range alone, a joint that the
    mobile task barely moves scales the static task's values of it a thousandfold (insertion's right forearm
    roll in transfer_cube's range: up to 1,284), where DDIM, clipping to [-1, 1], can never go."""
    a = np.concatenate(static.action)
    a[:, 14:] = 0.0
    return {**stats, "action_min": np.minimum(stats["action_min"], a.min(0) - ACTION_RANGE_MARGIN),
            "action_max": np.maximum(stats["action_max"], a.max(0) + ACTION_RANGE_MARGIN)}


def normalize_action(action: np.ndarray, stats: dict, how: str) -> np.ndarray:
    """meanstd: (a - mean) / std (ACT); minmax: the demonstrations' range to [-1, 1] (Diffusion)."""
    if how == "minmax":
        return (action - stats["action_min"]) / (stats["action_max"] - stats["action_min"]) * 2 - 1
    return (action - stats["action_mean"]) / stats["action_std"]


def unnormalize_action(action: np.ndarray, stats: dict, how: str) -> np.ndarray:
    if how == "minmax":
        return (action + 1) / 2 * (stats["action_max"] - stats["action_min"]) + stats["action_min"]
    return action * stats["action_std"] + stats["action_mean"]


def center_zoom(images: list[np.ndarray]) -> list[np.ndarray]:
    """The middle 95% of each image resized back: what a policy trained with augment_images saw on average."""
    h, w = images[0].shape[:2]
    M = cv2.getRotationMatrix2D((w / 2, h / 2), 0.0, 1 / 0.95)
    return [cv2.warpAffine(img, M, (w, h), borderMode=cv2.BORDER_REFLECT) for img in images]


def augment_images(images: list[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
    """A 95% random crop resized back, a rotation within 5 degrees and colour jitter, the same for every camera."""
    h, w = images[0].shape[:2]
    scale = 1 / 0.95
    cx, cy = w / 2 + rng.uniform(-0.025, 0.025) * w, h / 2 + rng.uniform(-0.025, 0.025) * h
    M = cv2.getRotationMatrix2D((cx, cy), rng.uniform(-5, 5), scale)
    M[:, 2] += (w / 2 - cx, h / 2 - cy)
    brightness, contrast, saturation = rng.uniform(0.7, 1.3), rng.uniform(0.6, 1.4), rng.uniform(0.5, 1.5)
    out = []
    for img in images:
        x = cv2.warpAffine(img, M, (w, h), borderMode=cv2.BORDER_REFLECT).astype(np.float32) * brightness
        x = (x - x.mean()) * contrast + x.mean()
        grey = x.mean(axis=2, keepdims=True)
        out.append(np.clip((x - grey) * saturation + grey, 0, 255).astype(np.uint8))
    return out


class Mixture(Dataset):
    """Sample number n -> one training item, drawn from a generator seeded by (seed, n).

    Tying every random choice to the sample's number makes the data stream a function of the step: resuming,
    or changing the number of workers, replays exactly the same batches.
    """

    def __init__(self, mobile: Pool, static: Pool | None, stats: dict, chunk_size: int, image_size, seed: int,
                 static_prob, augment: bool = False, qpos_noise: float = 0.0, action_norm: str = "meanstd",
                 clip_targets: bool = False):
        self.mobile, self.static = mobile, static
        self.stats = {k: v.astype(np.float32) for k, v in stats.items()}
        self.chunk_size, self.image_size, self.seed, self.augment = chunk_size, tuple(image_size), seed, augment
        self.action_norm, self.clip_targets = action_norm, clip_targets  # clip: normalized targets into [-1, 1]
        self.static_prob = static_prob  # a float, or a function of the sample number (pretraining schedules)
        self.qpos_noise = qpos_noise

    def __len__(self) -> int:
        return 2 ** 62  # sample numbers come from StepSampler, not from this length

    def __getitem__(self, n: int) -> dict:
        rng = np.random.default_rng([self.seed, n])
        p = self.static_prob(n) if callable(self.static_prob) else self.static_prob
        use_static = self.static is not None and rng.random() < p
        pool = self.static if use_static else self.mobile
        i, t = pool.locate(int(rng.integers(pool.steps)))
        data = pool.data
        action = data.action[i][t:t + self.chunk_size].copy()
        if use_static:
            action[:, 14:] = 0.0  # static ALOHA has no base: its base action is zero
        pad = self.chunk_size - len(action)
        is_pad = np.zeros(self.chunk_size, dtype=bool)
        if pad:
            is_pad[-pad:] = True
            action = np.concatenate([action, np.zeros((pad, action.shape[1]), np.float32)])
        images = [img if img.shape[:2] == self.image_size else
                  cv2.resize(img, self.image_size[::-1], interpolation=cv2.INTER_AREA)
                  for img in data.images(i, t)]
        if self.augment:
            images = augment_images(images, rng)
        s = self.stats
        qpos = data.qpos[i][t]
        if self.qpos_noise:  # the state seen, not the action targets: a copy of the motion so far says less
            qpos = qpos + rng.normal(0.0, self.qpos_noise, qpos.shape).astype(np.float32)
        action = normalize_action(action, s, self.action_norm)
        if self.clip_targets:
            action = np.clip(action, -1.0, 1.0)
        action[is_pad] = 0.0
        return {
            "qpos": torch.from_numpy((qpos - s["qpos_mean"]) / s["qpos_std"]),
            "images": torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2),  # uint8: to_device makes floats
            "action": torch.from_numpy(action),
            "is_pad": torch.from_numpy(is_pad),
            "is_static": torch.tensor(use_static),
        }


def to_device(batch: dict, device: torch.device) -> dict:
    """A collated batch on the device, its images as floats in [0, 1]. They travel from the loader's workers as
    uint8, a quarter of the bytes that float32 would take through shared memory and the collate."""
    out = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    out["images"] = out["images"].float().div_(255.0)
    return out


@dataclass
class StaticSchedule:
    """Pretraining (the paper's Table 4): static data only for the first `samples` samples, then mobile only.

    A class rather than a closure so that data workers started by spawning (macOS) can unpickle it."""
    samples: int

    def __call__(self, n: int) -> float:
        return 1.0 if n < self.samples else 0.0


class StepSampler(Sampler):
    """Sample numbers for steps [start, stop): this process's `batch` consecutive numbers of each step."""

    def __init__(self, start: int, stop: int, batch: int, rank: int = 0, world: int = 1):
        self.start, self.stop, self.batch, self.rank, self.world = start, stop, batch, rank, world

    def __iter__(self):
        for step in range(self.start, self.stop):
            first = (step * self.world + self.rank) * self.batch
            yield from range(first, first + self.batch)

    def __len__(self) -> int:
        return (self.stop - self.start) * self.batch


def split_episodes(n: int, train_ratio: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A seeded split of the mobile episodes. Below a ratio of 1, at least one validates when there are two or
    more; at 1 every episode trains, and there is no validation."""
    if not 0 < train_ratio <= 1:
        raise ValueError(f"--train-ratio must be in (0, 1], got {train_ratio}")
    order = np.random.default_rng(seed).permutation(n)
    n_val = 0 if n < 2 or train_ratio == 1 else min(n - 1, max(1, round((1 - train_ratio) * n)))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


# ----------------------------------------------------------------------------------------------------------------
# Checkpoints

def save_checkpoint(path: Path, state: dict) -> None:
    """Write to a temporary file, then rename: a crash never leaves half a checkpoint under the real name."""
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def read_checkpoint(path: str | Path, kind: str | None = None) -> dict:
    """Load a checkpoint as plain data (weights_only) and check that it is one, of the expected kind."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a damaged file, some with a page of advice on pickling
        first = " ".join(str(e).split()).split(". ")[0].rstrip(".")[:160]  # its first sentence, whole
        raise CheckpointError(f"{path}: not a readable checkpoint (torch.load: {type(e).__name__}: {first}); "
                              "expected a whole file that cotrain.py wrote") from None
    if not isinstance(ckpt, dict) or not {"kind", "config", "model", "stats", "camera_names"} <= set(ckpt):
        raise CheckpointError(f"{path}: not a policy checkpoint of this project (missing kind/config/model/stats)")
    if ckpt["kind"] not in POLICIES:
        raise CheckpointError(f"{path}: policy kind {ckpt['kind']!r} is unknown; expected one of {list(POLICIES)}")
    if kind is not None and ckpt["kind"] != kind:
        raise CheckpointError(f"{path}: holds a {ckpt['kind']!r} policy, not {kind!r}")
    return ckpt


def build_policy(ckpt: dict) -> torch.nn.Module:
    model_cls, config_cls, _ = POLICIES[ckpt["kind"]]
    model = model_cls(config_cls(**ckpt["config"]))
    model.load_state_dict(ckpt["model"])
    return model


class WithLoss(torch.nn.Module):
    """The policy's loss as forward(), so DistributedDataParallel sees the pass and averages the gradients."""

    def __init__(self, policy: torch.nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict) -> dict:
        return self.policy.loss(batch)


class LoadedPolicy:
    """A trained policy ready to act: raw images and qpos in, an action chunk in real units out."""

    def __init__(self, path: str | Path, device: str = "cpu", precision: str = "fp32"):
        ckpt = read_checkpoint(path)
        self.path, self.kind, self.device = Path(path), ckpt["kind"], pick_device(device)
        try:
            self.model = build_policy(ckpt).to(self.device).eval()
        except (RuntimeError, TypeError, KeyError) as e:
            raise CheckpointError(f"{path}: weights do not fit the {self.kind} config ({e})") from None
        # bf16: the weights cast once (autocast would cast them again at every query); a policy that keeps
        # some tensors in fp32 (VINN's retrieval index) says so with its own cast_for_inference
        self.dtype = torch.bfloat16 if use_bf16(precision, self.device) else torch.float32
        getattr(self.model, "cast_for_inference", self.model.to)(self.dtype)
        # channels_last convolutions: 2.4x faster bf16 queries at 480x640 on this CPU, the same numbers in fp32
        self.model.to(memory_format=torch.channels_last)
        self.camera_names = tuple(ckpt["camera_names"])
        if len(self.camera_names) != ckpt["config"].get("n_cameras", len(self.camera_names)):
            raise CheckpointError(f"{path}: {len(self.camera_names)} camera names {list(self.camera_names)} for a "
                                  f"model of {ckpt['config']['n_cameras']} cameras")
        self.image_size = tuple(ckpt["image_size"])
        self.chunk_size = int(ckpt["config"]["chunk_size"])
        self.task = ckpt.get("task")
        self.data_seeds = {int(s) for s in ckpt.get("data_seeds", [])}
        # the expert's parking-error bound its demonstrations were recorded with (None: unrecorded, or mixed)
        self.park_error = tuple(ckpt["park_error"]) if ckpt.get("park_error") else None
        self.step = int(ckpt.get("step", 0))
        self.train_config = dict(ckpt.get("train_config") or {})  # the TrainConfig it was trained with
        self.stats = {k: v.numpy() for k, v in ckpt["stats"].items()}
        self.augmented = bool(ckpt.get("augment", False))  # trained on augment_images: show it the centre crop
        self.action_norm = getattr(self.model, "action_normalization", "meanstd")
        self.draws_noise = getattr(self.model, "draws_noise", False)

    @torch.inference_mode()
    def act(self, images: dict[str, np.ndarray], qpos: np.ndarray) -> np.ndarray:
        s = self.stats
        frames = [images[cam] if images[cam].shape[:2] == self.image_size else
                  cv2.resize(images[cam], self.image_size[::-1], interpolation=cv2.INTER_AREA)
                  for cam in self.camera_names]
        if self.augmented:
            frames = center_zoom(frames)
        q = ((qpos - s["qpos_mean"]) / s["qpos_std"]).astype(np.float32)
        noise = {}
        if self.draws_noise:  # seeded by the observation: the same one gives the same chunk, in any process
            seed = zlib.crc32(q.tobytes(), zlib.crc32(b"".join(np.ascontiguousarray(f).tobytes() for f in frames)))
            shape = (1, self.chunk_size, int(self.model.cfg.action_dim))
            noise["noise"] = torch.randn(shape, generator=torch.Generator().manual_seed(seed)).to(self.device)
        x = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float().div_(255.0)[None]
        x = x.to(self.device, self.dtype)
        chunk = self.model.predict(x, torch.from_numpy(q)[None].to(self.device, self.dtype), **noise)
        return unnormalize_action(chunk[0].float().cpu().numpy(), s, self.action_norm)


def load_policy(path: str | Path, device: str = "cpu", precision: str = "fp32") -> LoadedPolicy:
    return LoadedPolicy(path, device, precision)


# ----------------------------------------------------------------------------------------------------------------
# Training

DEVICES = ("auto", "cpu", "cuda", "mps")


def check_device(name: str) -> None:
    """Refuse, in one line, a device this machine's torch cannot use."""
    if name == "cuda" and not torch.cuda.is_available():
        why = "built without CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
        raise ValueError(f"--device cuda: this torch ({torch.__version__}) is {why}; use --device cpu or auto")
    if name == "mps" and not torch.backends.mps.is_available():
        raise ValueError("--device mps: Apple's Metal is not available here; use --device cpu or auto")


def pick_device(name: str) -> torch.device:
    check_device(name)
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        return torch.device("mps" if torch.backends.mps.is_available() else "cpu")
    if name not in ("cpu", "cuda", "mps"):
        raise ValueError(f"--device must be auto, cpu, cuda or mps, got {name!r}")
    if name == "cuda":
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device(name)


def plot_curves(log: list[dict], out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    train = [r for r in log if "loss" in r]
    val = [r for r in log if "val_loss" in r]
    ax[0].plot([r["step"] for r in train], [r["loss"] for r in train], label="train loss")
    ax[0].plot([r["step"] for r in val], [r["val_loss"] for r in val], "o-", label="val loss")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].legend()
    not_terms = ("step", "loss", "val_loss", "static_frac", "lr", "samples_per_s")
    terms = [k for k in (train[0] if train else {}) if k not in not_terms]
    for key in terms:  # the loss's parts: ACT's l1 and kl, Diffusion's mse
        ax[1].plot([r["step"] for r in train], [r[key] for r in train], label=f"train {key}")
    ax[1].set_yscale("log")
    ax[1].set_xlabel("step")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)


PRECISIONS = ("auto", "bf16", "fp32")


def use_bf16(precision: str, device: torch.device) -> bool:
    """Whether to autocast to bfloat16. Without native bf16 units a CPU emulates it, slower than fp32."""
    if precision not in PRECISIONS:
        raise ValueError(f"--precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision == "bf16"
    if device.type == "cuda":  # bf16 tensor cores from Ampere (compute capability 8) on; older GPUs emulate it
        return torch.cuda.get_device_capability(device)[0] >= 8
    if device.type == "cpu":
        return torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    return False


_kept_freed_memory: bool | None = None  # keep_freed_memory's answer, once it has asked


def keep_freed_memory() -> bool:
    """Ask glibc, once per process, to keep freed memory for reuse instead of returning it to the system.

    A training step allocates and frees the same large activations every step; by default glibc serves
    each from a fresh mmap and unmaps it on free, so every step pays page faults for its whole working set
    (1.3-1.5x slower at 120x160 on two cores, more at larger images). The numbers computed do not change.
    Returns False where there is no glibc (macOS, musl): there it is a no-op.
    """
    global _kept_freed_memory
    if _kept_freed_memory is None:
        try:
            libc = ctypes.CDLL("libc.so.6")
            m_trim_threshold, m_mmap_max = -1, -4  # from glibc's malloc.h
            _kept_freed_memory = bool(libc.mallopt(m_mmap_max, 0)) and bool(libc.mallopt(m_trim_threshold,
                                                                                          2**31 - 1))
        except (OSError, AttributeError):
            _kept_freed_memory = False
    return _kept_freed_memory


def train(cfg: TrainConfig) -> dict:
    """Train a policy as configured; returns a summary (best validation loss, paths, speed)."""
    keep_freed_memory()
    ddp = "RANK" in os.environ
    rank, world = (int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])) if ddp else (0, 1)
    device = pick_device(cfg.device)
    if ddp:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            torch.cuda.set_device(device)
    try:
        return _train(cfg, device, rank, world)
    finally:
        if ddp:
            dist.destroy_process_group()


def _train(cfg: TrainConfig, device: torch.device, rank: int, world: int) -> dict:
    out = Path(cfg.out)
    master = rank == 0
    if not cfg.mobile:
        raise ValueError("--mobile needs at least one episode folder")
    if cfg.policy not in POLICIES:
        raise ValueError(f"unknown --policy {cfg.policy!r}: expected one of {list(POLICIES)}")
    if cfg.lr_schedule not in ("constant", "cosine"):
        raise ValueError(f"--lr-schedule must be constant or cosine, got {cfg.lr_schedule!r}")
    if not 0.0 <= cfg.static_prob <= 1.0:
        raise ValueError(f"--static-prob must be within [0, 1], got {cfg.static_prob}")
    if cfg.epochs < 0:
        raise ValueError(f"--epochs must be 0 (use --steps) or positive, got {cfg.epochs}")
    if cfg.static_range not in STATIC_RANGES:
        raise ValueError(f"--static-range must be one of {list(STATIC_RANGES)}, got {cfg.static_range!r}")
    if not cfg.resume and not cfg.overwrite:  # before any data is read: a slip costs a second, not a lost run
        cli.refuse_overwrite(earlier_outputs(out), "--resume to continue that run, or --overwrite")

    bf16 = use_bf16(cfg.precision, device)
    resume = read_checkpoint(out / "policy_last.ckpt", cfg.policy) if cfg.resume else None
    mobile = EpisodeSet(cfg.mobile, tuple(cfg.cameras) if cfg.cameras else None, cfg.base_smoothing)
    static = EpisodeSet(cfg.static, mobile.cameras, cfg.base_smoothing) if cfg.static else None
    stats = norm_stats(mobile)  # the mobile task's statistics alone (Diffusion's range: see widen_action_range)
    train_eps, val_eps = split_episodes(len(mobile), cfg.train_ratio, cfg.seed)
    image_size = tuple(cfg.image_size or mobile_image_size(mobile))
    if resume:  # the weights (and VINN's index, rebuilt at the end) belong to the cameras and size they saw
        for what, was, now in (("cameras", list(resume["camera_names"]), list(mobile.cameras)),
                               ("image size", list(resume["image_size"]), list(image_size))):
            if was != now:
                raise CheckpointError(f"{out / 'policy_last.ckpt'}: trained on {what} {was}, but this run's "
                                      f"are {now}; resume with the same --cameras and --image-size")

    model_cls, config_cls, config_from_preset = POLICIES[cfg.policy]
    overrides = {k: v for k, v in (("lr", cfg.lr), ("lr_backbone", cfg.lr_backbone),
                                   ("batch_size", cfg.batch_size), ("backbone_norm", cfg.backbone_norm),
                                   ("backbone_width", cfg.backbone_width), ("dec_layers", cfg.dec_layers),
                                   ("prediction", cfg.prediction))
                 if v is not None}
    if cfg.shared_backbone:
        overrides["shared_backbone"] = True
    model_cfg = (config_cls(**resume["config"]) if resume else
                 config_from_preset(cfg.preset, n_cameras=len(mobile.cameras), **overrides))
    torch.manual_seed(cfg.seed)
    model = model_cls(model_cfg)
    if cfg.backbone_weights and not resume:
        model.load_backbone(cfg.backbone_weights)
    model.to(device)
    optimizer = torch.optim.AdamW(model.param_groups(), fused=device.type in ("cpu", "cuda"))
    base_lrs = [group["lr"] for group in optimizer.param_groups]  # the schedule scales these
    step, best, log = 0, math.inf, []
    if resume:
        model.load_state_dict(resume["model"])
        optimizer.load_state_dict(resume["optimizer"])
        step, best = int(resume["step"]), float(resume["best_val"])
        torch.set_rng_state(resume["rng"])
        if device.type == "cuda" and "cuda_rng" in resume:  # dropout on a GPU draws from the GPU's generator
            torch.cuda.set_rng_state(resume["cuda_rng"], device)
        stats = {k: v.numpy() for k, v in resume["stats"].items()}
        if (out / "log.jsonl").exists():
            log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines() if line.strip()]
            log = [r for r in log if r["step"] <= step]
    bounds = set(mobile.park_errors)
    park_bound = bounds.pop() if len(bounds) == 1 else None  # one for all the demonstrations, or none to state
    augment = cfg.augment if cfg.augment is not None else getattr(model, "augment_by_default", False)
    if hasattr(model, "set_index"):  # VINN: checked now, not after the whole training
        if augment:
            raise ValueError("--augment: VINN's BYOL makes its own augmented views, and its index and queries use "
                             "the frames as recorded")
        if not len(val_eps):
            raise ValueError("VINN picks its k on validation episodes: --train-ratio must leave at least one out")
        model.clear_index()  # a resumed run's old index belongs to the old encoders
        model_cfg = model.cfg
    net = WithLoss(model)
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(net)

    B = model_cfg.batch_size
    per_step = B * world
    if cfg.epochs:
        drawn = int(mobile.lengths[train_eps].sum())
        if static is not None and cfg.static_prob > 0 and not cfg.pretrain_steps:
            drawn += int(static.lengths.sum())
        cfg = dataclasses.replace(cfg, steps=steps_for_epochs(cfg.epochs, drawn, per_step))
    total = cfg.pretrain_steps + cfg.steps
    if resume and step >= total:
        raise ValueError(f"--resume: {out / 'policy_last.ckpt'} has trained {step} steps, and --steps {cfg.steps}"
                         + (f" after --pretrain-steps {cfg.pretrain_steps}" if cfg.pretrain_steps else "")
                         + f" ends at {total}: to train on, pass a --steps that ends beyond {step}")

    if cfg.pretrain_steps and static is None:
        raise ValueError("--pretrain-steps needs --static data")
    static_prob = (StaticSchedule(cfg.pretrain_steps * per_step) if cfg.pretrain_steps else cfg.static_prob)
    action_norm = getattr(model, "action_normalization", "meanstd")
    if cfg.static_range != "widen" and action_norm != "minmax":
        raise ValueError(f"--static-range {cfg.static_range}: only for policies that scale actions to [-1, 1] "
                         f"(diffusion); {cfg.policy} normalizes by the mobile task's mean and std")
    clip_targets = cfg.static_range == "clip"  # a min-max policy's, past the check above
    if (action_norm == "minmax" and cfg.static_range == "widen" and static is not None
            and (cfg.static_prob > 0 or cfg.pretrain_steps) and not resume):
        stats = widen_action_range(stats, static)
    train_set = Mixture(Pool(mobile, train_eps), Pool(static, np.arange(len(static))) if static else None,
                        stats, model_cfg.chunk_size, image_size, cfg.seed, static_prob, augment, cfg.qpos_noise,
                        action_norm, clip_targets)
    loader = DataLoader(train_set, batch_size=B, sampler=StepSampler(step, total, B, rank, world),
                        num_workers=cfg.workers, prefetch_factor=4 if cfg.workers else None,
                        pin_memory=device.type == "cuda", worker_init_fn=ignore_interrupts,
                        generator=torch.Generator().manual_seed(cfg.seed))  # leaves the global RNG to dropout
    val_set = Mixture(Pool(mobile, val_eps), None, stats, model_cfg.chunk_size, image_size, cfg.seed + 1, 0.0,
                      action_norm=action_norm) \
        if len(val_eps) else None

    @torch.no_grad()
    def validate() -> float:
        model.eval()
        losses = []
        for k in range(cfg.val_batches):
            batch = torch.utils.data.default_collate([val_set[k * B + i] for i in range(B)])
            batch = to_device(batch, device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                losses.append(float(model.loss(batch)["loss"]))
        model.train()
        return float(np.mean(losses))

    # what runs, every default resolved: the config.json and checkpoint record these, not what was asked
    model_fields = {k: getattr(model_cfg, k, None) for k in ("lr", "lr_backbone", "backbone_norm", "backbone_width",
                                                              "dec_layers", "prediction", "shared_backbone")}
    ran = dataclasses.replace(cfg, batch_size=B, image_size=tuple(image_size), cameras=list(mobile.cameras),
                              augment=augment, precision="bf16" if bf16 else "fp32", device=str(device),
                              **model_fields)

    def checkpoint(name: str) -> None:
        save_checkpoint(out / name, {
            "kind": cfg.policy, "config": dataclasses.asdict(model_cfg), "model": model.state_dict(),
            "stats": {k: torch.from_numpy(np.asarray(v, np.float32)) for k, v in stats.items()},
            "camera_names": list(mobile.cameras), "image_size": list(image_size), "augment": augment,
            "task": next((t for t in mobile.tasks if t), None),
            "data_seeds": sorted({int(s) for s in mobile.seeds if s is not None}),
            "park_error": list(park_bound) if park_bound else None,
            "train_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(ran).items()},
            "step": step, "best_val": best, "optimizer": optimizer.state_dict(), "rng": torch.get_rng_state(),
            **({"cuda_rng": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {}),
        })

    if master:
        out.mkdir(parents=True, exist_ok=True)
        # the run's whole configuration as it ran; a resumed run's replaces the first one's
        cli.save_config(ran, out, {"model": dataclasses.asdict(model_cfg), "data": data_record(mobile, static),
                                   "world_size": world, "resumed_from_step": step if resume else None,
                                   "provenance": cli.provenance()})
        print(f"{len(mobile)} mobile episodes ({len(train_eps)} train, {len(val_eps)} val)"
              + (f", {len(static)} static episodes, static prob {cfg.static_prob}" if static else ", no co-training")
              + f"; cameras {list(mobile.cameras)} at {image_size[0]}x{image_size[1]}; {cfg.policy} "
              f"preset {cfg.preset}, batch {B} x {world} process(es), {device}", file=sys.stderr)
        print(f"precision {'bf16 autocast' if bf16 else 'fp32'} (--precision {cfg.precision}); allocator: "
              + ("glibc keeps freed memory" if keep_freed_memory() else "the system's default (no glibc)"),
              file=sys.stderr)
        if getattr(model_cfg, "backbone_norm", None) == "frozen_bn" and not cfg.backbone_weights and not resume:
            print("warning: a backbone with frozen batch norm from random weights has no normalization; its output "
                  "grows until the policy ignores qpos. Pass --backbone-weights FILE or --backbone-norm group_norm",
                  file=sys.stderr)
    model.train()
    bar = tqdm(total=total, initial=step, desc=out.name, disable=not master, dynamic_ncols=True)
    t_last, n_last = time.perf_counter(), step
    logf = open(out / "log.jsonl", "w") if master else None  # rewritten up to the resumed step
    stop = StopOnInterrupt(enabled=world == 1)  # DDP: torchrun handles Ctrl-C for all its processes
    try:
        for r in log if master else ():
            logf.write(json.dumps(r) + "\n")
        for batch in loader:
            batch = to_device(batch, device)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                losses = net(batch)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            for group, base in zip(optimizer.param_groups, base_lrs, strict=True):
                group["lr"] = base * lr_factor(cfg, step, total)
            optimizer.step()
            if hasattr(model, "after_step"):  # Diffusion's EMA of the weights
                model.after_step()
            step += 1
            if not master:
                continue
            row = {"step": step, **{k: float(v.detach()) for k, v in losses.items()},
                   "static_frac": float(batch["is_static"].float().mean()), "lr": optimizer.param_groups[0]["lr"]}
            now = time.perf_counter()
            if step % 10 == 0 or step == total:
                row["samples_per_s"] = (step - n_last) * per_step / (now - t_last)
                t_last, n_last = now, step
                bar.set_postfix(loss=f"{row['loss']:.3f}", samples_s=f"{row['samples_per_s']:.1f}", refresh=False)
            bar.update(1)
            if step % cfg.val_every == 0 or step == total:
                if val_set is not None:
                    row["val_loss"] = validate()
                    if row["val_loss"] < best:
                        best = row["val_loss"]
                        checkpoint("policy_best.ckpt")
                checkpoint("policy_last.ckpt")
                if val_set is None:
                    checkpoint("policy_best.ckpt")
            log.append(row)
            logf.write(json.dumps(row) + "\n")
            logf.flush()
            if stop.requested:  # Ctrl-C: this step is whole, so it is the one to resume from
                if step % cfg.val_every:
                    checkpoint("policy_last.ckpt")
                raise TrainingInterrupted(step, total, out / "policy_last.ckpt")
        if master and hasattr(model, "set_index"):  # VINN: the retrieval index and its k, from the final encoders
            model_cfg = build_retrieval(model, mobile, train_eps, val_eps, stats, image_size, device)
            checkpoint("policy_last.ckpt")
            checkpoint("policy_best.ckpt")  # one index, built once: the last encoders'
        if master:
            plot_curves(log, out / "curves.png")
    finally:
        stop.restore()
        bar.close()
        if logf:
            logf.close()
    return {"best_val": best, "step": step, "out": str(out)}


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by Ctrl-C after a whole step, its checkpoint saved for --resume."""

    def __init__(self, step: int, total: int, ckpt: Path):
        super().__init__(step, total, ckpt)
        self.step, self.total, self.ckpt = step, total, ckpt


class StopOnInterrupt:
    """While training, the first Ctrl-C asks the loop to stop once the step in progress is done and saved (a
    KeyboardInterrupt mid-step would leave the weights half-updated); a second one stops at once."""

    def __init__(self, enabled: bool = True):
        self.requested, self._previous = False, None
        if enabled and threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        tqdm.write("stopping after this step to save policy_last.ckpt (Ctrl-C again: stop now, unsaved)",
                   file=sys.stderr)

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def ignore_interrupts(_worker_id: int) -> None:
    """A data-loading worker leaves Ctrl-C to the training process, which stops cleanly; a worker killed by it
    would end the run with the loader's error instead."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


RUN_OUTPUTS = ("policy_last.ckpt", "policy_best.ckpt", "log.jsonl")  # what a new run in the folder would replace


def earlier_outputs(out: Path) -> list[Path]:
    return [out / name for name in RUN_OUTPUTS if (out / name).exists()]


def data_record(mobile: "EpisodeSet", static: "EpisodeSet | None") -> dict:
    """What the run was trained on, as read from the episode files (a run folder then says it without them)."""
    def one(data: "EpisodeSet") -> dict:
        return {"episodes": len(data), "steps": int(data.lengths.sum()), "tasks": sorted({t for t in data.tasks if t}),
                "cameras": list(data.cameras), "image_size": list(mobile_image_size(data)),
                "codecs": sorted(data.codecs), "park_error": sorted({tuple(b) for b in data.park_errors if b})}
    return {"mobile": one(mobile), "static": one(static) if static is not None else None}


@torch.no_grad()
def build_retrieval(model: torch.nn.Module, mobile: EpisodeSet, train_eps: np.ndarray, val_eps: np.ndarray,
                    stats: dict, image_size: tuple[int, int], device: torch.device, val_every: int = 5):
    """VINN after its BYOL training: every step of the training episodes into the retrieval index, then k set
    by the lowest error on the validation episodes' steps (every val_every-th). Returns the updated config."""
    model.eval()
    chunk = model.cfg.chunk_size

    def encode(episodes, every):
        feats, qpos, actions, chunks, lengths = [], [], [], [], []
        for i in episodes:
            steps = np.arange(0, mobile.lengths[i], every)
            a = normalize_action(mobile.action[i], stats, "meanstd").astype(np.float32)
            for start in range(0, len(steps), 64):
                frames = [[img if img.shape[:2] == image_size else
                           cv2.resize(img, image_size[::-1], interpolation=cv2.INTER_AREA)
                           for img in mobile.images(i, int(t))] for t in steps[start:start + 64]]
                x = torch.from_numpy(np.stack(frames)).permute(0, 1, 4, 2, 3).float().div_(255.0)
                feats.append(model.features(x.to(device)).cpu())
            qpos.append((mobile.qpos[i][steps] - stats["qpos_mean"]) / stats["qpos_std"])
            actions.append(a[steps])
            chunks.append(chunk_targets(a, chunk)[steps])
            lengths.append(len(steps))
        return (torch.cat(feats), torch.from_numpy(np.concatenate(qpos)).float(),
                torch.from_numpy(np.concatenate(actions)), torch.from_numpy(np.concatenate(chunks)), lengths)

    features, qpos, actions, _, lengths = encode(train_eps, 1)
    model.set_index(features.to(device), qpos.to(device), actions.to(device), lengths)
    val_features, val_qpos, _, val_chunks, _ = encode(val_eps, val_every)
    errors = model.select_k(val_features.to(device), val_qpos.to(device), val_chunks.to(device))
    print(f"VINN: {len(features)} steps in the index; k = {model.cfg.k} (validation L1 {errors[model.cfg.k]:.4f}, "
          f"k = 1: {errors[1]:.4f})", file=sys.stderr)
    model.train()
    return model.cfg


def steps_for_epochs(epochs: float, samples: int, per_step: int) -> int:
    """Optimizer steps for `epochs` passes over `samples` at `per_step` samples a step (at least one)."""
    return max(1, math.ceil(epochs * samples / per_step))


def lr_factor(cfg: TrainConfig, step: int, total: int) -> float:
    """The learning rate of optimizer step `step` (0-based) as a fraction of the configured one; a function of
    the step alone, so a resumed run continues the schedule exactly."""
    if cfg.lr_schedule == "constant":
        return 1.0
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    span = max(1, total - cfg.warmup_steps)
    return 0.5 * (1 + math.cos(math.pi * (step - cfg.warmup_steps) / span))


def mobile_image_size(data: EpisodeSet) -> tuple[int, int]:
    return tuple(data.images(0, 0)[0].shape[:2])


# ----------------------------------------------------------------------------------------------------------------
# Command line

def build_parser() -> argparse.ArgumentParser:
    """The command line: one flag per TrainConfig field, its default and help from the dataclass; counts, sizes and
    rates checked as they are read."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add = functools.partial(cli.add_field, p, TrainConfig)
    count, positive = cli.at_least(0), cli.at_least(1)
    add("mobile", required=True, metavar="DIR")
    add("static", nargs="*", metavar="DIR")
    add("static_prob", type=cli.within(0.0, 1.0))
    add("pretrain_steps", type=count)
    add("policy", choices=list(POLICIES))
    add("preset")
    add("steps", type=positive)
    add("epochs", type=cli.at_least(0.0, float))
    add("batch_size", type=positive)
    add("lr", type=cli.within(0.0, math.inf, low_open=True))
    add("lr_backbone", type=cli.at_least(0.0, float))
    add("lr_schedule", choices=["constant", "cosine"])
    add("warmup_steps", type=count)
    add("shared_backbone")
    add("backbone_norm", choices=BACKBONE_NORMS)
    add("backbone_width", metavar="CHANNELS", type=positive)
    add("dec_layers", metavar="N", type=positive)
    add("prediction", choices=list(PREDICTIONS))
    add("static_range", choices=list(STATIC_RANGES))
    add("image_size", metavar=("H", "W"), type=positive)
    add("cameras", metavar="CAM")
    add("augment")
    add("qpos_noise", type=cli.at_least(0.0, float))
    add("base_smoothing", type=positive)
    add("train_ratio", type=cli.within(0.0, 1.0, low_open=True))
    add("val_every", type=positive)
    add("val_batches", type=positive)
    add("backbone_weights", metavar="PATH")
    add("workers", type=count)
    add("device", choices=DEVICES)
    add("precision", choices=PRECISIONS)
    p.add_argument("--bf16", dest="precision", action="store_const", const="bf16", help="the same as --precision bf16")
    add("seed")
    add("out")
    resume = p.add_mutually_exclusive_group()
    cli.add_field(resume, TrainConfig, "resume")
    cli.add_field(resume, TrainConfig, "overwrite")
    return p


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    p = build_parser()
    args = p.parse_args(argv)
    try:
        check_smoothing(args.base_smoothing)
        check_device(args.device)
    except ValueError as e:
        p.error(str(e))
    return TrainConfig(**vars(args))


def resume_command(argv: list[str]) -> str:
    """The command line that continues an interrupted run: the same flags, with --resume for --overwrite."""
    args = [a for a in argv if a != "--overwrite"]
    return shlex.join(["python", "cotrain.py", *args, *([] if "--resume" in args else ["--resume"])])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    cfg = parse_args(argv)
    try:
        summary = train(cfg)
    except (EpisodeError, CheckpointError, ValueError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except TrainingInterrupted as e:
        print(f"interrupted at step {e.step} of {e.total}: {e.ckpt} saved; continue with: {resume_command(argv)}",
              file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted before a step was saved", file=sys.stderr)
        return 130
    if "RANK" not in os.environ or os.environ["RANK"] == "0":
        best = (f"best validation loss {summary['best_val']:.4f}" if math.isfinite(summary["best_val"])
                else "no validation episodes")
        print(f"done: step {summary['step']}, {best}, checkpoints in {summary['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
