"""VINN with action chunking, as Mobile ALOHA runs it: a self-supervised image encoder and nearest neighbours.

Training learns only a representation; acting is retrieval from the demonstrations.

    BYOL (training, the image encoder only): two augmented views v1, v2 of each image;
        online: ResNet18 (group norm) -> average pool (8 x backbone_width) -> projector MLP -> predictor MLP
        target: a copy of the encoder and projector, moved towards the online one after every step
            (target = m * target + (1 - m) * online, m = target_momentum)
        loss = 2 - 2 cos(online(v1), target(v2)), symmetrized over the two views
    index (after training): for every step of the training episodes, [camera features side by side (each
        camera weighted by camera_weights), qpos] and the next chunk_size actions (the episode's last action
        repeated past its end)
    act: distance_i = |features - features_i| + state_weight * |qpos - qpos_i|;
        the k nearest chunks averaged with weights softmax(-distance);
        k is the one with the lowest error on the validation episodes, stored with the index.

With co-training the encoder sees the static data's frames too; the index holds the mobile task's steps
alone (its actions are the only ones to retrieve). qpos and actions are in cotrain.py's normalized units.
"""

import copy
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from act import RESNET18_WIDTH, ResNet18, check_backbone_width, from_preset


@dataclass
class VINNConfig:
    """Everything that shapes one VINN policy; `asdict` of it goes in checkpoints."""

    state_dim: int = 14  # qpos size
    action_dim: int = 16  # 14 arm targets + base linear and angular velocity
    n_cameras: int = 3  # images per sample
    chunk_size: int = 100  # actions each neighbour contributes (the paper's VINN + chunking)
    shared_backbone: bool = False  # one encoder for all cameras instead of one per camera
    backbone_width: int = RESNET18_WIDTH  # ResNet18's first-stage channels (layer4 has 8x); narrower is faster
    projection_dim: int = 256  # BYOL's projector and predictor output
    hidden_dim: int = 4096  # BYOL's MLP hidden width
    target_momentum: float = 0.9  # the appendix's BYOL momentum: the target network's moving-average rate
    state_weight: float = 5.0  # qpos distance weight against the image features'
    camera_weights: tuple[float, ...] = ()  # per-camera feature weights; () means 1 for each (the paper's 1:1:1)
    max_k: int = 400  # the largest k the validation search tries
    k: int = 0  # neighbours averaged; set by the validation search after training (0: not yet)
    index_size: int = 0  # steps in the retrieval index (0: not built yet)
    lr: float = 3e-4  # AdamW learning rate (BYOL)
    lr_backbone: float = 3e-4  # AdamW learning rate of the ResNet18 encoders
    weight_decay: float = 1.5e-6  # AdamW weight decay (BYOL)
    batch_size: int = 128  # images per BYOL step

    def __post_init__(self):
        self.camera_weights = tuple(self.camera_weights)
        if self.camera_weights and len(self.camera_weights) != self.n_cameras:
            raise ValueError(f"camera_weights has {len(self.camera_weights)} entries for {self.n_cameras} cameras")
        if not 0.0 <= self.target_momentum < 1.0:
            raise ValueError(f"target_momentum must be within [0, 1), got {self.target_momentum}")
        for name in ("chunk_size", "n_cameras", "max_k", "projection_dim", "hidden_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        check_backbone_width(self.backbone_width)


PRESETS: dict[str, VINNConfig] = {
    "paper": VINNConfig(),
    "cpu": VINNConfig(hidden_dim=1024, projection_dim=128, shared_backbone=True, batch_size=32),
    "tiny": VINNConfig(hidden_dim=32, projection_dim=16, shared_backbone=True, backbone_width=16, chunk_size=10,
                       max_k=20, lr=1e-3, lr_backbone=1e-3, batch_size=8),
}


def make_config(preset: str, **overrides) -> VINNConfig:
    """A copy of a preset with some fields changed; names are checked so a typo fails loudly."""
    norm = overrides.pop("backbone_norm", "group_norm")
    if norm != "group_norm":
        raise ValueError(f"backbone_norm {norm!r}: VINN's encoders always use group norm (they train from scratch)")
    return from_preset(PRESETS, "VINN", preset, overrides)


# ---------------------------------------------------------------------------------------------------------------
# BYOL


def mlp(c_in: int, hidden: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(c_in, hidden), nn.BatchNorm1d(hidden), nn.ReLU(), nn.Linear(hidden, c_out))


class Encoder(nn.Module):
    """ResNet18 (group norm) and global average pooling: an image to 8 x width features."""

    def __init__(self, width: int):
        super().__init__()
        self.backbone = ResNet18("group_norm", width)

    def forward(self, x: Tensor) -> Tensor:
        return self.backbone(x).mean(dim=(2, 3))


def random_views(x: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """One augmented view per image (B, 3, H, W): a random crop of 60-100% of the area at an aspect near the
    image's, resized back, with random brightness, contrast and saturation. The views BYOL learns to match."""
    B, _, H, W = x.shape
    dev = x.device
    u = torch.rand(B, 6, generator=generator).to(dev)
    scale = (0.6 + 0.4 * u[:, 0]).sqrt()  # side fraction
    aspect = torch.exp((u[:, 1] - 0.5) * 0.4)
    sx, sy = (scale * aspect.sqrt()).clamp(max=1), (scale / aspect.sqrt()).clamp(max=1)
    tx, ty = (1 - sx) * (2 * u[:, 2] - 1), (1 - sy) * (2 * u[:, 3] - 1)
    theta = torch.zeros(B, 2, 3, device=dev)
    theta[:, 0, 0], theta[:, 0, 2], theta[:, 1, 1], theta[:, 1, 2] = sx, tx, sy, ty
    grid = F.affine_grid(theta.to(x.dtype), list(x.shape), align_corners=False)
    out = F.grid_sample(x, grid, align_corners=False, padding_mode="reflection")
    brightness = (0.6 + 0.8 * u[:, 4]).view(B, 1, 1, 1).to(x.dtype)
    contrast = (0.6 + 0.8 * u[:, 5]).view(B, 1, 1, 1).to(x.dtype)
    out = out * brightness
    mean = out.mean(dim=(1, 2, 3), keepdim=True)
    out = (out - mean) * contrast + mean
    grey = out.mean(dim=1, keepdim=True)
    saturation = (0.5 + torch.rand(B, 1, 1, 1, generator=generator)).to(dev, x.dtype)
    return ((out - grey) * saturation + grey).clamp(0, 1)


def byol_loss(prediction: Tensor, target: Tensor) -> Tensor:
    """2 - 2 cos(prediction, target) per pair, averaged; the target carries no gradient."""
    return (2 - 2 * F.cosine_similarity(prediction.float(), target.detach().float(), dim=-1)).mean()


class VINN(nn.Module):
    """BYOL encoders to train (`loss`, `after_step`), then an index of the demonstrations to act from
    (`build_index`, `select_k`, `predict`). Works in cotrain.py's normalized units."""

    kind = "vinn"

    def __init__(self, cfg: VINNConfig):
        super().__init__()
        self.cfg = cfg
        n_enc = 1 if cfg.shared_backbone else cfg.n_cameras
        self.encoders = nn.ModuleList(Encoder(cfg.backbone_width) for _ in range(n_enc))
        channels = self.encoders[0].backbone.channels
        self.projectors = nn.ModuleList(mlp(channels, cfg.hidden_dim, cfg.projection_dim)
                                        for _ in range(n_enc))
        self.predictors = nn.ModuleList(mlp(cfg.projection_dim, cfg.hidden_dim, cfg.projection_dim)
                                        for _ in range(n_enc))
        self.target_encoders = copy.deepcopy(self.encoders).requires_grad_(False)
        self.target_projectors = copy.deepcopy(self.projectors).requires_grad_(False)
        # the retrieval index, one row per demonstrated step: its features, qpos and action, and the row of its
        # episode's last step (a chunk is the rows from here on, the last one repeated past the episode's end)
        n, d = cfg.index_size, channels * cfg.n_cameras
        self.register_buffer("index_features", torch.zeros(n, d))
        self.register_buffer("index_qpos", torch.zeros(n, cfg.state_dim))
        self.register_buffer("index_actions", torch.zeros(n, cfg.action_dim))
        self.register_buffer("index_last", torch.zeros(n, dtype=torch.long))

    # --- BYOL -----------------------------------------------------------------------------------------------
    def loss(self, batch: dict) -> dict[str, Tensor]:
        """BYOL on every camera image of the batch (the other fields are not used)."""
        images = batch["images"]
        self._check(images)
        B, n = images.shape[:2]
        losses = []
        for cam in range(n):
            e = 0 if len(self.encoders) == 1 else cam
            x = images[:, cam]
            v1, v2 = random_views(x), random_views(x)
            views = torch.cat([v1, v2])
            online = self.predictors[e](self.projectors[e](self.encoders[e](views)))
            with torch.no_grad():
                target = self.target_projectors[e](self.target_encoders[e](views))
            p1, p2 = online.chunk(2)
            t1, t2 = target.chunk(2)
            losses.append(byol_loss(p1, t2) + byol_loss(p2, t1))
        loss = torch.stack(losses).mean()
        return {"loss": loss, "byol": loss}

    @torch.no_grad()
    def after_step(self) -> None:
        """target = m * target + (1 - m) * online, for the encoders and projectors."""
        m = self.cfg.target_momentum
        for target, online in ((self.target_encoders, self.encoders), (self.target_projectors, self.projectors)):
            for t, o in zip(target.parameters(), online.parameters(), strict=True):
                t.lerp_(o.detach(), 1 - m)
            for t, o in zip(target.buffers(), online.buffers(), strict=True):
                t.copy_(o)

    def param_groups(self) -> list[dict]:
        """AdamW groups: the ResNet18s at lr_backbone, the MLPs at lr (the targets are not trained)."""
        cfg = self.cfg
        backbone = list(self.encoders.parameters())
        rest = list(self.projectors.parameters()) + list(self.predictors.parameters())
        return [{"params": rest, "lr": cfg.lr, "weight_decay": cfg.weight_decay},
                {"params": backbone, "lr": cfg.lr_backbone, "weight_decay": cfg.weight_decay}]

    def load_backbone(self, path: str) -> None:
        raise ValueError(f"{path}: VINN's encoders use group norm and train from scratch with BYOL here; "
                         "a torchvision ResNet18 file does not load into them")

    def _check(self, images: Tensor) -> None:
        if images.dim() != 5 or images.shape[1] != self.cfg.n_cameras:
            raise ValueError(f"images must be (B, {self.cfg.n_cameras}, 3, H, W), got {tuple(images.shape)}")

    # --- retrieval ------------------------------------------------------------------------------------------
    @torch.no_grad()
    def features(self, images: Tensor) -> Tensor:
        """(B, n_cams, 3, H, W) -> (B, C n_cams): each camera's online encoder features, times its weight."""
        self._check(images)
        weights = self.cfg.camera_weights or (1.0,) * self.cfg.n_cameras
        out = [weights[c] * self.encoders[0 if len(self.encoders) == 1 else c](images[:, c]).float()
               for c in range(images.shape[1])]
        return torch.cat(out, dim=1)

    def distances(self, features: Tensor, qpos: Tensor, index: slice | Tensor = slice(None)) -> Tensor:
        """(B, N) distances from each query to the index entries: feature distance + state_weight * qpos's."""
        d = torch.cdist(features.float(), self.index_features[index])
        return d + self.cfg.state_weight * torch.cdist(qpos.float(), self.index_qpos[index])

    def chunks(self, rows: Tensor) -> Tensor:
        """Index rows (...) -> their next chunk_size actions (..., chunk_size, action_dim)."""
        steps = rows[..., None] + torch.arange(self.cfg.chunk_size, device=rows.device)
        return self.index_actions[torch.minimum(steps, self.index_last[rows][..., None])]

    def blend(self, distances: Tensor, k: int) -> Tensor:
        """The k nearest rows' chunks averaged with weights softmax(-distance): (B, N) -> (B, chunk, D)."""
        nearest, rows = distances.topk(min(k, distances.shape[1]), dim=1, largest=False)
        weights = torch.softmax(-nearest, dim=1)  # (B, k)
        return torch.einsum("bk,bkcd->bcd", weights, self.chunks(rows))

    def clear_index(self) -> None:
        self.set_index(self.index_features[:0], self.index_qpos[:0], self.index_actions[:0], [])
        self.cfg = replace(self.cfg, k=0)

    def cast_for_inference(self, dtype: torch.dtype) -> None:
        """The encoders in `dtype`; the index stays float32, so bf16 rounds neither distances nor actions."""
        self.encoders.to(dtype)

    def set_index(self, features: Tensor, qpos: Tensor, actions: Tensor, episode_lengths: list[int]) -> None:
        """Hold these demonstrated steps, episode after episode, as the retrieval index (the config records its
        size, so a checkpoint reloads)."""
        if len(features) != sum(episode_lengths) or not len(features) == len(qpos) == len(actions):
            raise ValueError(f"{len(features)} features, {len(qpos)} qpos and {len(actions)} actions for "
                             f"episodes of {sum(episode_lengths)} steps")
        ends = np.cumsum(episode_lengths, dtype=np.int64)
        last = np.repeat(ends - 1, episode_lengths)
        self.cfg = replace(self.cfg, index_size=len(features))
        self.index_features = features.float()
        self.index_qpos = qpos.float()
        self.index_actions = actions.float()
        self.index_last = torch.as_tensor(last, dtype=torch.long, device=features.device)

    def select_k(self, features: Tensor, qpos: Tensor, chunks: Tensor, batch: int = 16) -> dict[int, float]:
        """Set k to the one whose blended chunk is nearest (mean L1) to these held-out steps' true chunks;
        returns the error of every k tried. Every k in one pass per query: with e_i = exp(-(d_i - d_1)),
        the blend of the k nearest is cumsum(e_i chunk_i) / cumsum(e_i) at k."""
        if not len(self.index_features):
            raise ValueError("select_k needs an index: call set_index first")
        max_k = min(self.cfg.max_k, len(self.index_features))
        total = torch.zeros(max_k, dtype=torch.float64)
        for start in range(0, len(features), batch):
            d = self.distances(features[start:start + batch], qpos[start:start + batch])
            nearest, rows = d.topk(max_k, dim=1, largest=False)
            e = torch.exp(-(nearest - nearest[:, :1]))  # (b, max_k), the nearest 1
            blended = (e[..., None, None] * self.chunks(rows)).cumsum(1) / e.cumsum(1)[..., None, None]
            total += (blended - chunks[start:start + batch, None]).abs().mean(dim=(2, 3)).sum(0).double().cpu()
        errors = {k + 1: float(v) / len(features) for k, v in enumerate(total)}
        best = min(errors, key=errors.get)
        self.cfg = replace(self.cfg, k=best)
        return errors

    @torch.no_grad()
    def predict(self, images: Tensor, qpos: Tensor) -> Tensor:
        """The blended chunk (B, chunk_size, action_dim) of the k nearest demonstrated steps."""
        if not self.cfg.index_size or not self.cfg.k:
            raise ValueError("this VINN has no retrieval index or no k yet (cotrain.py builds both after training)")
        return self.blend(self.distances(self.features(images), qpos), self.cfg.k)


def chunk_targets(actions: np.ndarray, chunk_size: int) -> np.ndarray:
    """(T, D) actions -> (T, chunk_size, D): step t's next chunk_size actions, the last one repeated past the end."""
    T = len(actions)
    return actions[np.minimum(np.arange(T)[:, None] + np.arange(chunk_size)[None], T - 1)]
