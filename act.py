"""ACT (Action Chunking with Transformers) as Mobile ALOHA trains it: one policy, read top to bottom.

The model sees the robot state (qpos, 14 normalized joints) and one image per camera and predicts the next
chunk_size actions (16 normalized values each: 14 arm targets + base linear and angular velocity) at once.

    images (B, n_cams, 3, H, W) in [0, 1] -> ImageNet normalization -> ResNet18 per camera (or shared)
        -> layer4 features side by side along width -> 1x1 conv to hidden_dim -> image tokens + 2-D sine positions
    training: CVAE encoder([CLS, qpos, action_1..k]) -> (mu, logvar) -> z = mu + std * eps
    inference: z = 0
    transformer encoder([latent(z), qpos, image tokens]) -> decoder(chunk_size learned queries)
        -> LAST decoder layer (after the final norm) -> Linear -> actions (B, chunk_size, 16)
    loss = L1 over non-padded steps + kl_weight * KL(posterior || N(0, I))

Differences from the reference code (tonyzhaozh/act, MarkFzp/act-plus-plus), each on purpose:
- the last decoder layer feeds the action head (the reference takes the first, so 6 of its 7 layers are unused);
- the L1 mean runs over non-padded entries only (the reference also counts padding, so padding dilutes it);
- there is no is_pad head (the reference computes one and never uses it);
- the 2-D sine positions span the cameras' concatenated feature map, so tokens of different cameras differ in
  position (the reference repeats one camera's positions for every camera);
- ResNet18 is written here with torchvision's parameter names; `load_backbone` reads torchvision's weight file.
"""

import math
from dataclasses import dataclass, fields, replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RESNET18_WIDTH = 64  # channels of ResNet18's first stage; torchvision's weights have this width
BACKBONE_NORMS = ("frozen_bn", "group_norm")  # the backbone's normalization layers (NORMS below builds them)


def check_backbone_width(width: int) -> None:
    """Group norm takes 16 channels a group, so every stage's width must be a multiple of 16."""
    if width < 16 or width % 16:
        raise ValueError(f"backbone_width must be a positive multiple of 16 (ResNet18's is {RESNET18_WIDTH}), "
                         f"got {width}")


@dataclass
class ACTConfig:
    """Everything that shapes one ACT model and its optimizer; a plain dict of it (`asdict`) goes in checkpoints."""

    state_dim: int = 14  # qpos size: 2 arms x (6 joints + gripper)
    action_dim: int = 16  # 14 arm targets + base linear and angular velocity
    n_cameras: int = 3  # images per sample (cam_high, cam_left_wrist, cam_right_wrist)
    chunk_size: int = 45  # actions predicted per query (k in the paper)
    hidden_dim: int = 512  # transformer width
    dim_feedforward: int = 3200  # width of each transformer layer's feed-forward block
    enc_layers: int = 4  # layers of the policy encoder and of the CVAE encoder
    dec_layers: int = 7  # layers of the policy decoder
    nheads: int = 8  # attention heads
    dropout: float = 0.1  # dropout in every transformer layer
    latent_dim: int = 32  # size of the CVAE style variable z
    kl_weight: float = 10.0  # beta: weight of the KL term in the loss
    shared_backbone: bool = False  # one ResNet18 for all cameras (ACT) or one per camera (Mobile ALOHA)
    backbone_norm: str = "frozen_bn"  # frozen_bn (for ImageNet weights) or group_norm (trained from scratch)
    backbone_width: int = RESNET18_WIDTH  # ResNet18's first-stage channels (layer4 has 8x); narrower is faster
    lr: float = 2e-5  # AdamW learning rate of everything but the backbones
    lr_backbone: float = 1e-5  # AdamW learning rate of the ResNet18 backbones
    weight_decay: float = 1e-4  # AdamW weight decay, all parameters
    batch_size: int = 16  # samples per training step

    def __post_init__(self):
        if self.hidden_dim % self.nheads:
            raise ValueError(f"hidden_dim {self.hidden_dim} must be divisible by nheads {self.nheads}")
        if self.hidden_dim % 4:  # each image axis gets hidden_dim/2 channels of sin-cos pairs
            raise ValueError(f"hidden_dim {self.hidden_dim} must be a multiple of 4")
        if self.backbone_norm not in BACKBONE_NORMS:
            raise ValueError(f"backbone_norm must be one of {list(BACKBONE_NORMS)}, got {self.backbone_norm!r}")
        check_backbone_width(self.backbone_width)
        for name in ("state_dim", "action_dim", "n_cameras", "chunk_size", "enc_layers", "dec_layers", "latent_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


PRESETS: dict[str, ACTConfig] = {
    # the Mobile ALOHA paper's appendix
    "paper": ACTConfig(),
    # trains on 2 CPU cores in minutes to hours; chunk 45 kept so base delay and chunking mean the same as on the
    # robot. The backbone usually starts from random weights here (no download), so it learns at the full rate.
    # A ResNet18 from random weights with frozen batch norm has no normalization at all, and learns slowly;
    # group norm (as Diffusion Policy trains its encoders from scratch) is used instead.
    "cpu": ACTConfig(hidden_dim=256, dim_feedforward=1024, enc_layers=2, dec_layers=4, nheads=8,
                     backbone_norm="group_norm", lr=1e-4, lr_backbone=1e-4, batch_size=8),
    # tests: every part present, each as small as it goes; no dropout, which only slows a 32-wide model down.
    # Group norm here too: trained from random weights without it, the backbone's output grows until its
    # token drowns the qpos token in the encoder's layer norm, and the policy ignores its inputs.
    # A quarter-width ResNet18 (16 channels up to 128): at test image sizes the full width's weight gradients
    # are most of a step.
    "tiny": ACTConfig(hidden_dim=32, dim_feedforward=64, enc_layers=1, dec_layers=1, nheads=2, chunk_size=10,
                      dropout=0.0, backbone_norm="group_norm", backbone_width=16, lr=3e-3, lr_backbone=1e-4,
                      batch_size=4),
}


def from_preset(presets: dict, kind: str, preset: str, overrides: dict):
    """A copy of presets[preset] with some fields changed; names are checked so a typo fails loudly.
    Shared by every policy's make_config (kind names the policy in the messages)."""
    if preset not in presets:
        raise ValueError(f"unknown {kind} preset {preset!r}; valid presets: {', '.join(presets)}")
    cls = type(presets[preset])
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {', '.join(unknown)}; valid fields: {', '.join(names)}")
    return replace(presets[preset], **overrides)


def make_config(preset: str, **overrides) -> ACTConfig:
    """A copy of a preset with some fields changed; names are checked so a typo fails loudly."""
    return from_preset(PRESETS, "ACT", preset, overrides)


# ---------------------------------------------------------------------------------------------------------------
# ResNet18 with frozen batch norm


class FrozenBatchNorm2d(nn.Module):
    """Batch norm with fixed statistics and affine terms, all buffers: small batches cannot disturb them."""

    def __init__(self, channels: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.register_buffer("weight", torch.ones(channels))
        self.register_buffer("bias", torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))

    def forward(self, x: Tensor) -> Tensor:
        # in float32 whatever the buffers were cast to: in bf16, eps would vanish against running_var near 1
        scale = self.weight.float() * (self.running_var.float() + self.eps).rsqrt()
        shift = self.bias.float() - self.running_mean.float() * scale
        # in x's dtype, so bf16 activations stay bf16 under autocast
        return x * scale.to(x.dtype)[:, None, None] + shift.to(x.dtype)[:, None, None]


def group_norm(channels: int) -> nn.GroupNorm:
    """16 channels a group, as Diffusion Policy's encoders trained from scratch use."""
    return nn.GroupNorm(channels // 16, channels)


NORMS = {"frozen_bn": FrozenBatchNorm2d, "group_norm": group_norm}


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual; a 1x1 conv matches the shortcut when the shape changes."""

    def __init__(self, c_in: int, c_out: int, stride: int, norm=FrozenBatchNorm2d):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.bn1 = norm(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = norm(c_out)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), norm(c_out))

    def forward(self, x: Tensor) -> Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        shortcut = x if self.downsample is None else self.downsample(x)
        return F.relu(out + shortcut)


class ResNet18(nn.Module):
    """ResNet18 up to layer4 (8 x width channels, stride 32), named like torchvision's so its weight files load.

    norm "frozen_bn" is ResNet18 as ACT uses it, for ImageNet weights; "group_norm" for training from scratch.
    width 64 is ResNet18's; a narrower one has the same layers with fewer channels (and loads no ImageNet file)."""

    def __init__(self, norm: str = "frozen_bn", width: int = RESNET18_WIDTH):
        super().__init__()
        layer, w = NORMS[norm], width
        self.channels = 8 * w  # layer4's output
        self.conv1 = nn.Conv2d(3, w, 7, stride=2, padding=3, bias=False)
        self.bn1 = layer(w)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = nn.Sequential(BasicBlock(w, w, 1, layer), BasicBlock(w, w, 1, layer))
        self.layer2 = nn.Sequential(BasicBlock(w, 2 * w, 2, layer), BasicBlock(2 * w, 2 * w, 1, layer))
        self.layer3 = nn.Sequential(BasicBlock(2 * w, 4 * w, 2, layer), BasicBlock(4 * w, 4 * w, 1, layer))
        self.layer4 = nn.Sequential(BasicBlock(4 * w, 8 * w, 2, layer), BasicBlock(8 * w, 8 * w, 1, layer))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


# ---------------------------------------------------------------------------------------------------------------
# Transformer (DETR style: post-norm, positions added to queries and keys in every layer, never to values)


def sinusoid(positions: Tensor, dim: int, temperature: float = 10000.0) -> Tensor:
    """(n,) float positions -> (n, dim) embedding [sin(p/t^(0/dim)), cos(p/t^(0/dim)), sin(p/t^(2/dim)), ...]."""
    i = torch.arange(dim, device=positions.device)
    angles = positions[:, None].float() / temperature ** (2 * (i // 2) / dim)
    return torch.where(i % 2 == 0, angles.sin(), angles.cos())


def sine_positions_2d(h: int, w: int, dim: int, device: torch.device) -> Tensor:
    """(h*w, dim) positions of a feature map, row-major: first half encodes the row, second half the column.

    Coordinates run 1..n scaled to (0, 2*pi], so the embedding does not depend on the image size."""
    scale, eps = 2 * math.pi, 1e-6
    rows = sinusoid(torch.arange(1, h + 1, device=device) / (h + eps) * scale, dim // 2)
    cols = sinusoid(torch.arange(1, w + 1, device=device) / (w + eps) * scale, dim // 2)
    return torch.cat([rows[:, None].expand(h, w, -1), cols[None].expand(h, w, -1)], dim=2).reshape(h * w, dim)


def feed_forward(cfg: ACTConfig) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cfg.hidden_dim, cfg.dim_feedforward), nn.ReLU(), nn.Dropout(cfg.dropout),
                         nn.Linear(cfg.dim_feedforward, cfg.hidden_dim))


class EncoderLayer(nn.Module):
    """Self-attention then feed-forward, each followed by residual + LayerNorm (post-norm, as DETR)."""

    def __init__(self, cfg: ACTConfig):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(cfg.hidden_dim, cfg.nheads, dropout=cfg.dropout, batch_first=True)
        self.ff = feed_forward(cfg)
        self.norm1, self.norm2 = nn.LayerNorm(cfg.hidden_dim), nn.LayerNorm(cfg.hidden_dim)
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(self, src: Tensor, pos: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        q = src + pos
        attn = self.self_attn(q, q, src, key_padding_mask=key_padding_mask, need_weights=False)[0]
        src = self.norm1(src + self.dropout(attn))
        return self.norm2(src + self.dropout(self.ff(src)))


class DecoderLayer(nn.Module):
    """Self-attention among the queries, cross-attention to the encoder's memory, feed-forward; post-norm."""

    def __init__(self, cfg: ACTConfig):
        super().__init__()
        d = cfg.hidden_dim
        self.self_attn = nn.MultiheadAttention(d, cfg.nheads, dropout=cfg.dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, cfg.nheads, dropout=cfg.dropout, batch_first=True)
        self.ff = feed_forward(cfg)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(self, tgt: Tensor, memory: Tensor, pos: Tensor, query_pos: Tensor) -> Tensor:
        q = tgt + query_pos
        tgt = self.norm1(tgt + self.dropout(self.self_attn(q, q, tgt, need_weights=False)[0]))
        attn = self.cross_attn(tgt + query_pos, memory + pos, memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.dropout(attn))
        return self.norm3(tgt + self.dropout(self.ff(tgt)))


class Encoder(nn.Module):
    def __init__(self, cfg: ACTConfig, n_layers: int):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(cfg) for _ in range(n_layers))

    def forward(self, src: Tensor, pos: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        for layer in self.layers:
            src = layer(src, pos, key_padding_mask)
        return src


class Decoder(nn.Module):
    def __init__(self, cfg: ACTConfig):
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.dec_layers))
        self.norm = nn.LayerNorm(cfg.hidden_dim)

    def forward(self, tgt: Tensor, memory: Tensor, pos: Tensor, query_pos: Tensor) -> Tensor:
        for layer in self.layers:
            tgt = layer(tgt, memory, pos, query_pos)
        return self.norm(tgt)  # the last layer's output: every layer counts


# ---------------------------------------------------------------------------------------------------------------
# ACT


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)), summed over latent dims and averaged over the batch."""
    return (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=1).mean()


class ACT(nn.Module):
    """The ACT policy in normalized space: `loss(batch)` to train, `predict(images, qpos)` to act."""

    kind = "act"

    def __init__(self, cfg: ACTConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.hidden_dim
        # vision: ResNet18(s) and one 1x1 projection shared by all cameras
        self.backbones = nn.ModuleList(ResNet18(cfg.backbone_norm, cfg.backbone_width)
                                       for _ in range(1 if cfg.shared_backbone else cfg.n_cameras))
        self.register_buffer("pixel_mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(IMAGENET_STD).view(3, 1, 1), persistent=False)
        self.input_proj = nn.Conv2d(self.backbones[0].channels, d, 1)
        # CVAE encoder: [CLS, qpos, actions] -> (mu, logvar); training only
        self.cls_embed = nn.Embedding(1, d)
        self.encoder_joint_proj = nn.Linear(cfg.state_dim, d)
        self.encoder_action_proj = nn.Linear(cfg.action_dim, d)
        self.register_buffer("cvae_pos", sinusoid(torch.arange(2 + cfg.chunk_size), d), persistent=False)
        self.cvae_encoder = Encoder(cfg, cfg.enc_layers)
        self.latent_proj = nn.Linear(d, 2 * cfg.latent_dim)
        # policy: [z, qpos, image tokens] -> encoder -> decoder(queries) -> actions
        self.latent_out_proj = nn.Linear(cfg.latent_dim, d)
        self.input_proj_robot_state = nn.Linear(cfg.state_dim, d)
        self.additional_pos_embed = nn.Embedding(2, d)  # positions of the z and qpos tokens
        self.encoder = Encoder(cfg, cfg.enc_layers)
        self.decoder = Decoder(cfg)
        self.query_embed = nn.Embedding(cfg.chunk_size, d)
        self.action_head = nn.Linear(d, cfg.action_dim)
        for stack in (self.cvae_encoder, self.encoder, self.decoder):
            for p in stack.parameters():
                if p.dim() > 1:
                    nn.init.xavier_uniform_(p)

    def encode_latent(self, qpos: Tensor, actions: Tensor, is_pad: Tensor | None) -> tuple[Tensor, Tensor]:
        """The CVAE posterior over z given the state and the true action chunk, ignoring padded steps."""
        B, k = actions.shape[:2]
        cls = self.cls_embed.weight.expand(B, 1, -1)
        tokens = torch.cat([cls, self.encoder_joint_proj(qpos)[:, None], self.encoder_action_proj(actions)], dim=1)
        if is_pad is None:
            is_pad = torch.zeros(B, k, dtype=torch.bool, device=actions.device)
        mask = torch.cat([torch.zeros(B, 2, dtype=torch.bool, device=is_pad.device), is_pad.bool()], dim=1)
        out = self.cvae_encoder(tokens, self.cvae_pos[: 2 + k].to(tokens.dtype), mask)
        mu, logvar = self.latent_proj(out[:, 0]).float().chunk(2, dim=-1)
        return mu, logvar

    def image_tokens(self, images: Tensor) -> tuple[Tensor, Tensor]:
        """(B, n_cams, 3, H, W) in [0, 1] -> tokens (B, h * n_cams * w, hidden) and their positions."""
        B, n = images.shape[:2]
        x = (images - self.pixel_mean) / self.pixel_std
        # images in the layout of the backbone's weights (channels_last after model.to(memory_format=...))
        layout = (torch.channels_last if self.backbones[0].conv1.weight.is_contiguous(memory_format=torch.channels_last)
                  else torch.contiguous_format)
        if len(self.backbones) == 1:  # one batched pass over all cameras
            features = self.backbones[0](x.flatten(0, 1).contiguous(memory_format=layout)).unflatten(0, (B, n))
        else:
            features = torch.stack([backbone(x[:, i].contiguous(memory_format=layout))
                                    for i, backbone in enumerate(self.backbones)], dim=1)
        features = features.permute(0, 2, 3, 1, 4).flatten(3)  # cameras side by side: (B, C, h, n * w)
        features = self.input_proj(features)
        h, w = features.shape[-2:]
        return features.flatten(2).transpose(1, 2), sine_positions_2d(h, w, self.cfg.hidden_dim, images.device)

    def forward(self, qpos: Tensor, images: Tensor, actions: Tensor | None = None,
                is_pad: Tensor | None = None) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """Predict (B, chunk_size, action_dim); with actions, z comes from the posterior and (mu, logvar) too."""
        cfg = self.cfg
        if images.dim() != 5 or images.shape[1] != cfg.n_cameras:
            raise ValueError(f"images must be (B, {cfg.n_cameras}, 3, H, W), got {tuple(images.shape)}")
        if actions is None:
            latent = None
            z = qpos.new_zeros(qpos.shape[0], cfg.latent_dim)
        else:
            if actions.shape[1:] != (cfg.chunk_size, cfg.action_dim):
                raise ValueError(f"actions must be (B, {cfg.chunk_size}, {cfg.action_dim}), "
                                 f"got {tuple(actions.shape)}")
            latent = self.encode_latent(qpos, actions, is_pad)
            mu, logvar = latent
            z = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
        tokens, image_pos = self.image_tokens(images)
        state = torch.stack([self.latent_out_proj(z), self.input_proj_robot_state(qpos)], dim=1)
        src = torch.cat([state.to(tokens.dtype), tokens], dim=1)
        pos = torch.cat([self.additional_pos_embed.weight, image_pos]).to(src.dtype)
        memory = self.encoder(src, pos)
        query_pos = self.query_embed.weight.to(src.dtype)
        tgt = torch.zeros(src.shape[0], cfg.chunk_size, cfg.hidden_dim, dtype=src.dtype, device=src.device)
        return self.action_head(self.decoder(tgt, memory, pos, query_pos)), latent

    def loss(self, batch: dict) -> dict[str, Tensor]:
        """L1 over the non-padded steps + kl_weight * KL, in float32 whatever the autocast dtype."""
        actions, is_pad = batch["action"], batch["is_pad"].bool()
        a_hat, (mu, logvar) = self(batch["qpos"], batch["images"], actions, is_pad)
        valid = ~is_pad[..., None]  # (B, k, 1)
        error = torch.where(valid, (actions.float() - a_hat.float()).abs(), 0.0)
        l1 = error.sum() / (valid.sum() * self.cfg.action_dim).clamp(min=1)
        kl = kl_divergence(mu.float(), logvar.float())
        return {"loss": l1 + self.cfg.kl_weight * kl, "l1": l1, "kl": kl}

    @torch.no_grad()
    def predict(self, images: Tensor, qpos: Tensor) -> Tensor:
        """The action chunk (B, chunk_size, action_dim) at z = 0, the prior's mean. Call `eval()` first."""
        return self(qpos, images)[0].float()

    def param_groups(self) -> list[dict]:
        """AdamW groups: the backbones at lr_backbone, everything else at lr."""
        backbone = list(self.backbones.parameters())
        ids = {id(p) for p in backbone}
        rest = [p for p in self.parameters() if id(p) not in ids]
        cfg = self.cfg
        return [{"params": rest, "lr": cfg.lr, "weight_decay": cfg.weight_decay},
                {"params": backbone, "lr": cfg.lr_backbone, "weight_decay": cfg.weight_decay}]

    def load_backbone(self, path: str) -> None:
        """Load a torchvision-format resnet18 state_dict file (e.g. ImageNet weights) into every backbone."""
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:
            raise ValueError(f"{path}: cannot read it as a torch state dict ({type(e).__name__}: {e})") from e
        if not isinstance(state, dict) or not all(isinstance(k, str) and torch.is_tensor(v) for k, v in state.items()):
            raise ValueError(f"{path}: not a state dict (a dict of parameter name -> tensor)")
        state = {k: v for k, v in state.items() if not k.startswith("fc.") and not k.endswith(".num_batches_tracked")}
        expected = self.backbones[0].state_dict()
        if self.cfg.backbone_norm == "group_norm" and any(k.endswith("running_mean") for k in state):
            raise ValueError(f"{path}: a batch-norm ResNet18 (e.g. ImageNet weights), but this model's backbone uses "
                             "group norm; train with backbone_norm frozen_bn (--backbone-norm frozen_bn) to load it")
        problems = []
        if missing := sorted(expected.keys() - state.keys()):
            problems.append(f"missing keys {missing}")
        if unexpected := sorted(state.keys() - expected.keys()):
            problems.append(f"unexpected keys {unexpected}")
        if wrong := [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in expected.items()
                     if k in state and state[k].shape != v.shape]:
            width = state["conv1.weight"].shape[0] if "conv1.weight" in state else None
            if width is not None and width != self.cfg.backbone_width:
                raise ValueError(f"{path}: a ResNet18 of width {width}, but this model's backbone_width is "
                                 f"{self.cfg.backbone_width}; train with --backbone-width {width} to load it")
            problems.append(f"wrong shapes {wrong}")
        if problems:
            raise ValueError(f"{path}: not a torchvision resnet18 state dict: {'; '.join(problems)}")
        for backbone in self.backbones:
            backbone.load_state_dict(state)
