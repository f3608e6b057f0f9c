"""Diffusion Policy as Mobile ALOHA trains it: one policy, read top to bottom.

The model sees the robot state (qpos, 14 normalized joints) and one image per camera, and turns Gaussian
noise into a chunk of chunk_size actions (16 values each, scaled to [-1, 1] by the demonstrations' min and
max) by repeated denoising.

    images (B, n_cams, 3, H, W) in [0, 1] -> ResNet18 with group norm per camera (or shared)
        -> spatial softmax: num_keypoints expected (x, y) positions -> Linear -> feature_dim per camera
    condition = [camera features..., qpos]
    noise predictor: a 1-D temporal convolutional U-Net over the chunk (B, 16, chunk_size), every residual
        block modulated by FiLM (a scale and a bias per channel) from [diffusion step embedding, condition]
    training (DDPM, train_steps = 50): t ~ U{0..T-1}, eps ~ N(0, I),
        x_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps;  loss = MSE(eps_hat(x_t, t), eps) over non-padded steps
        (prediction "sample": the U-Net predicts the clean chunk a instead, loss = MSE(a_hat, a), and
        eps_hat = (x_t - sqrt(abar_t) a_hat) / sqrt(1 - abar_t) where DDIM needs it)
    inference (DDIM, inference_steps = 10, deterministic): x ~ N(0, I); for t = 45, 40, ..., 0:
        x0 = clip((x - sqrt(1 - abar_t) eps_hat) / sqrt(abar_t), -1, 1)
        x = sqrt(abar_prev) x0 + sqrt(1 - abar_prev) eps_hat
    an exponential moving average of the weights (decay 1 - (1 + n)^-ema_power) is what acts and what evaluation
    runs.

The noise schedule is the squared-cosine one (Nichol and Dhariwal, 2021), as the reference code configures
its scheduler. Images are not ImageNet-normalized (the encoders train from scratch, as the reference's do).
"""

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from act import RESNET18_WIDTH, ResNet18, check_backbone_width, from_preset, sinusoid

PREDICTIONS = ("epsilon", "sample")


@dataclass
class DiffusionConfig:
    """Everything that shapes one Diffusion Policy and its optimizer; `asdict` of it goes in checkpoints."""

    state_dim: int = 14  # qpos size: 2 arms x (6 joints + gripper)
    action_dim: int = 16  # 14 arm targets + base linear and angular velocity
    n_cameras: int = 3  # images per sample
    chunk_size: int = 64  # actions denoised per query; a multiple of 2^(len(down_dims) - 1)
    shared_backbone: bool = False  # one ResNet18 for all cameras instead of one per camera
    backbone_width: int = RESNET18_WIDTH  # ResNet18's first-stage channels (layer4 has 8x); narrower is faster
    num_keypoints: int = 32  # spatial-softmax keypoints per camera
    feature_dim: int = 64  # each camera's feature after the keypoints
    down_dims: tuple[int, ...] = (256, 512, 1024)  # U-Net channels at each resolution
    kernel_size: int = 5  # temporal convolution width
    n_groups: int = 8  # group norm groups in the U-Net
    step_embed_dim: int = 256  # diffusion step embedding size
    train_steps: int = 50  # DDPM noise levels in training
    prediction: str = "epsilon"  # what the U-Net predicts: epsilon (the noise, as the paper) or sample (the clean
                                 # chunk, which at high noise is plain regression on the observation)
    inference_steps: int = 10  # DDIM steps at inference
    ema_power: float = 0.75  # EMA decay 1 - (1 + n)^-power after n updates
    ema_max_decay: float = 0.9999  # the EMA decay's ceiling
    lr: float = 1e-4  # AdamW learning rate of the U-Net and the keypoint layers
    lr_backbone: float = 1e-4  # AdamW learning rate of the ResNet18 encoders
    weight_decay: float = 0.0  # AdamW weight decay
    batch_size: int = 32  # samples per training step

    def __post_init__(self):
        self.down_dims = tuple(self.down_dims)  # a list after a round trip through a checkpoint
        stride = 2 ** (len(self.down_dims) - 1)
        if self.chunk_size % stride:
            raise ValueError(f"chunk_size {self.chunk_size} must be a multiple of {stride} (the U-Net halves it "
                             f"{len(self.down_dims) - 1} times)")
        if any(d % self.n_groups for d in self.down_dims):
            raise ValueError(f"every down_dims entry must be divisible by n_groups {self.n_groups}: {self.down_dims}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if not 1 <= self.inference_steps <= self.train_steps:
            raise ValueError(f"inference_steps must be within 1..train_steps ({self.train_steps}), "
                             f"got {self.inference_steps}")
        for name in ("state_dim", "action_dim", "n_cameras", "num_keypoints", "feature_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        check_backbone_width(self.backbone_width)


PRESETS: dict[str, DiffusionConfig] = {
    # the Mobile ALOHA paper's appendix (and the reference code's U-Net)
    "paper": DiffusionConfig(),
    # two CPU cores: a narrower U-Net, one encoder for all cameras, smaller batches
    "cpu": DiffusionConfig(down_dims=(64, 128, 256), step_embed_dim=64, shared_backbone=True, batch_size=8),
    # tests: every part present, each as small as it goes
    "tiny": DiffusionConfig(chunk_size=8, down_dims=(16, 32), n_groups=4, step_embed_dim=16, num_keypoints=4,
                            feature_dim=8, shared_backbone=True, backbone_width=16, lr=1e-3, lr_backbone=1e-3,
                            batch_size=4),
}


def make_config(preset: str, **overrides) -> DiffusionConfig:
    """A copy of a preset with some fields changed; names are checked so a typo fails loudly."""
    norm = overrides.pop("backbone_norm", "group_norm")
    if norm != "group_norm":
        raise ValueError(f"backbone_norm {norm!r}: Diffusion Policy's encoders always use group norm (they train "
                         "from scratch)")
    return from_preset(PRESETS, "Diffusion", preset, overrides)


# ---------------------------------------------------------------------------------------------------------------
# Noise schedule: DDPM forward process, DDIM reverse steps


def squared_cosine_alphas_cumprod(train_steps: int, max_beta: float = 0.999) -> Tensor:
    """abar_t for t = 0..T-1 from alpha_bar(s) = cos((s + 0.008) / 1.008 * pi / 2)^2, each beta capped."""
    def alpha_bar(s: float) -> float:
        return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = torch.tensor([min(1 - alpha_bar((i + 1) / train_steps) / alpha_bar(i / train_steps), max_beta)
                          for i in range(train_steps)], dtype=torch.float64)
    return torch.cumprod(1 - betas, dim=0)


def add_noise(x0: Tensor, noise: Tensor, t: Tensor, alphas_cumprod: Tensor) -> Tensor:
    """The forward process: x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise, t per sample."""
    abar = alphas_cumprod.to(x0.device)[t].to(x0.dtype).view(-1, *([1] * (x0.dim() - 1)))
    return abar.sqrt() * x0 + (1 - abar).sqrt() * noise


def ddim_timesteps(train_steps: int, inference_steps: int) -> list[int]:
    """The noise levels DDIM visits, highest first: 45, 40, ..., 0 for 50 and 10."""
    stride = train_steps // inference_steps
    return [i * stride for i in range(inference_steps)][::-1]


def eps_from_sample(x: Tensor, x0: Tensor, t: int, alphas_cumprod: Tensor) -> Tensor:
    """The noise that a predicted clean chunk x0 implies at level t (the forward process solved for it)."""
    abar = float(alphas_cumprod[t])
    return (x - math.sqrt(abar) * x0) / math.sqrt(1 - abar)


def ddim_step(x: Tensor, eps: Tensor, t: int, t_prev: int, alphas_cumprod: Tensor) -> Tensor:
    """One deterministic DDIM update (eta = 0) from level t to t_prev (t_prev < 0: the clean sample, abar 1),
    with the predicted clean chunk clipped to [-1, 1], the range actions are scaled to."""
    abar = float(alphas_cumprod[t])
    abar_prev = float(alphas_cumprod[t_prev]) if t_prev >= 0 else 1.0
    x0 = ((x - math.sqrt(1 - abar) * eps) / math.sqrt(abar)).clamp(-1, 1)
    return math.sqrt(abar_prev) * x0 + math.sqrt(1 - abar_prev) * eps


# ---------------------------------------------------------------------------------------------------------------
# Observation encoder


class SpatialSoftmax(nn.Module):
    """Feature map -> num_keypoints expected (x, y) image positions in [-1, 1]: where each keypoint's
    softmax over the map puts its mass. Position, not appearance, is what a reach needs."""

    def __init__(self, channels: int, num_keypoints: int):
        super().__init__()
        self.keypoints = nn.Conv2d(channels, num_keypoints, 1)

    def forward(self, features: Tensor) -> Tensor:
        B, _, h, w = features.shape
        attention = self.keypoints(features).flatten(2).float().softmax(dim=-1)  # (B, K, h*w)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=features.device),
                                torch.linspace(-1, 1, w, device=features.device), indexing="ij")
        grid = torch.stack([xs.flatten(), ys.flatten()], dim=1)  # (h*w, 2)
        return (attention @ grid).flatten(1).to(features.dtype)  # (B, 2K): x0, y0, x1, y1, ...


class CameraEncoder(nn.Module):
    """ResNet18 (group norm) -> spatial softmax -> Linear: one camera image to feature_dim values."""

    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.backbone = ResNet18("group_norm", cfg.backbone_width)
        self.pool = SpatialSoftmax(self.backbone.channels, cfg.num_keypoints)
        self.out = nn.Linear(2 * cfg.num_keypoints, cfg.feature_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.pool(self.backbone(x)))


# ---------------------------------------------------------------------------------------------------------------
# Noise predictor: a 1-D temporal U-Net with FiLM conditioning


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, keeping the length."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2)
        self.norm = nn.GroupNorm(n_groups, c_out)

    def forward(self, x: Tensor) -> Tensor:
        return F.mish(self.norm(self.conv(x)))


class FiLMBlock(nn.Module):
    """Two conv blocks with a residual; between them the condition scales and shifts every channel (FiLM)."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel_size, n_groups)
        self.block2 = ConvBlock(c_out, c_out, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = scale * self.block1(x) + bias
        return self.block2(out) + self.residual(x)


class TemporalUnet(nn.Module):
    """(B, action_dim, k) noisy chunk, step t, condition -> (B, action_dim, k) predicted noise."""

    def __init__(self, cfg: DiffusionConfig, cond_dim: int):
        super().__init__()
        e, k, g = cfg.step_embed_dim, cfg.kernel_size, cfg.n_groups
        self.step_embed_dim = e
        self.step_mlp = nn.Sequential(nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e))
        cond = e + cond_dim
        dims = (cfg.action_dim, *cfg.down_dims)
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            last = i == len(cfg.down_dims) - 1
            self.down.append(nn.ModuleList([FiLMBlock(c_in, c_out, cond, k, g), FiLMBlock(c_out, c_out, cond, k, g),
                                            nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, 2, 1)]))
        mid = cfg.down_dims[-1]
        self.mid = nn.ModuleList([FiLMBlock(mid, mid, cond, k, g), FiLMBlock(mid, mid, cond, k, g)])
        self.up = nn.ModuleList()
        for c_skip, c_out in zip(cfg.down_dims[:0:-1], cfg.down_dims[-2::-1], strict=True):
            self.up.append(nn.ModuleList([FiLMBlock(2 * c_skip, c_out, cond, k, g),
                                          FiLMBlock(c_out, c_out, cond, k, g),
                                          nn.ConvTranspose1d(c_out, c_out, 4, 2, 1)]))
        self.final = nn.Sequential(ConvBlock(cfg.down_dims[0], cfg.down_dims[0], k, g),
                                   nn.Conv1d(cfg.down_dims[0], cfg.action_dim, 1))

    def forward(self, x: Tensor, t: Tensor, cond: Tensor) -> Tensor:
        c = torch.cat([self.step_mlp(sinusoid(t, self.step_embed_dim).to(cond.dtype)), cond], dim=-1)
        skips = []
        for block1, block2, down in self.down:
            x = block2(block1(x, c), c)
            skips.append(x)
            x = down(x)
        for block in self.mid:
            x = block(x, c)
        for (block1, block2, up), skip in zip(self.up, skips[:0:-1], strict=True):  # the first is unused
            x = up(block2(block1(torch.cat([x, skip], dim=1), c), c))
        return self.final(x)


# ---------------------------------------------------------------------------------------------------------------
# Diffusion Policy


class DiffusionNet(nn.Module):
    """The trained parts: camera encoders and the noise predictor."""

    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.cfg = cfg
        self.encoders = nn.ModuleList(CameraEncoder(cfg) for _ in range(1 if cfg.shared_backbone else cfg.n_cameras))
        self.unet = TemporalUnet(cfg, cfg.feature_dim * cfg.n_cameras + cfg.state_dim)

    def condition(self, images: Tensor, qpos: Tensor) -> Tensor:
        B, n = images.shape[:2]
        if len(self.encoders) == 1:  # one batched pass over all cameras
            features = self.encoders[0](images.flatten(0, 1)).unflatten(0, (B, n)).flatten(1)
        else:
            features = torch.cat([enc(images[:, i]) for i, enc in enumerate(self.encoders)], dim=1)
        return torch.cat([features, qpos.to(features.dtype)], dim=1)


class DiffusionPolicy(nn.Module):
    """Diffusion Policy in normalized space (actions in [-1, 1]): `loss(batch)` to train, `predict(images,
    qpos)` to act with the EMA weights, `after_step()` after every optimizer step to update them."""

    kind = "diffusion"
    action_normalization = "minmax"  # cotrain.py scales this policy's actions to [-1, 1] by the data's min/max
    augment_by_default = True  # the paper trains it on augmented images
    draws_noise = True  # predict() takes the starting noise: cotrain.LoadedPolicy seeds it by the observation

    def __init__(self, cfg: DiffusionConfig):
        super().__init__()
        self.cfg = cfg
        self.net = DiffusionNet(cfg)
        self.ema = copy.deepcopy(self.net).requires_grad_(False)  # saved with the model; what predict() runs
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        # float64 on the CPU, not a buffer: a cast of the model to bf16 must not round the schedule
        self.alphas_cumprod = squared_cosine_alphas_cumprod(cfg.train_steps)
        self._schedule_on: dict[torch.device, Tensor] = {}  # float32 copies per device, made once

    def _check(self, images: Tensor) -> None:
        if images.dim() != 5 or images.shape[1] != self.cfg.n_cameras:
            raise ValueError(f"images must be (B, {self.cfg.n_cameras}, 3, H, W), got {tuple(images.shape)}")

    def loss(self, batch: dict) -> dict[str, Tensor]:
        """MSE between the true and the predicted noise (or clean chunk) over the non-padded steps, in float32.
        In eval mode (validation) it is the EMA weights' loss: those are what acts, so they choose
        policy_best.ckpt."""
        net = self.net if self.training else self.ema
        images, actions, is_pad = batch["images"], batch["action"], batch["is_pad"].bool()
        self._check(images)
        B = actions.shape[0]
        if actions.shape[1:] != (self.cfg.chunk_size, self.cfg.action_dim):
            raise ValueError(f"actions must be (B, {self.cfg.chunk_size}, {self.cfg.action_dim}), "
                             f"got {tuple(actions.shape)}")
        cond = net.condition(images, batch["qpos"])
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.cfg.train_steps, (B,), device=actions.device)
        if actions.device not in self._schedule_on:  # float32: MPS has no float64
            self._schedule_on[actions.device] = self.alphas_cumprod.float().to(actions.device)
        noisy = add_noise(actions, noise, t, self._schedule_on[actions.device])
        out = net.unet(noisy.transpose(1, 2).to(cond.dtype), t, cond).transpose(1, 2).float()
        target = noise if self.cfg.prediction == "epsilon" else actions
        valid = ~is_pad[..., None]
        squared = torch.where(valid, (out - target.float()) ** 2, 0.0)
        mse = squared.sum() / (valid.sum() * self.cfg.action_dim).clamp(min=1)
        return {"loss": mse, "mse": mse}

    @torch.no_grad()
    def after_step(self) -> None:
        """ema = decay * ema + (1 - decay) * weights, decay = 1 - (1 + n)^-power after n earlier updates:
        0 at the first (a copy), rising towards ema_max_decay."""
        n = int(self.ema_updates)
        decay = min(1 - (1 + n) ** -self.cfg.ema_power, self.cfg.ema_max_decay)
        for ema, p in zip(self.ema.parameters(), self.net.parameters(), strict=True):
            ema.lerp_(p.detach(), 1 - decay)
        for ema, b in zip(self.ema.buffers(), self.net.buffers(), strict=True):
            ema.copy_(b)
        self.ema_updates += 1

    @torch.no_grad()
    def predict(self, images: Tensor, qpos: Tensor, noise: Tensor | None = None) -> Tensor:
        """The action chunk (B, chunk_size, action_dim) in [-1, 1], denoised by DDIM with the EMA weights from
        `noise` (default: fresh Gaussian noise)."""
        self._check(images)
        cfg = self.cfg
        cond = self.ema.condition(images, qpos)
        x = noise if noise is not None else torch.randn(images.shape[0], cfg.chunk_size, cfg.action_dim,
                                                        device=images.device)
        x = x.transpose(1, 2).to(cond.dtype)
        steps = ddim_timesteps(cfg.train_steps, cfg.inference_steps)
        stride = cfg.train_steps // cfg.inference_steps
        acp = self.alphas_cumprod
        for t in steps:
            out = self.ema.unet(x, torch.full((x.shape[0],), t, device=x.device), cond).float()
            eps = out if cfg.prediction == "epsilon" else eps_from_sample(x.float(), out, t, acp)
            x = ddim_step(x.float(), eps, t, t - stride, acp).to(cond.dtype)
        return x.transpose(1, 2).float()

    def param_groups(self) -> list[dict]:
        """AdamW groups: the encoders' ResNet18s at lr_backbone, everything else trained at lr (not the EMA)."""
        backbone = [p for enc in self.net.encoders for p in enc.backbone.parameters()]
        ids = {id(p) for p in backbone}
        rest = [p for p in self.net.parameters() if id(p) not in ids]
        cfg = self.cfg
        return [{"params": rest, "lr": cfg.lr, "weight_decay": cfg.weight_decay},
                {"params": backbone, "lr": cfg.lr_backbone, "weight_decay": cfg.weight_decay}]

    def load_backbone(self, path: str) -> None:
        raise ValueError(f"{path}: Diffusion Policy's encoders use group norm and train from scratch here; "
                         "a torchvision ResNet18 file does not load into them")
