"""Tests for act.py: shapes, the last decoder layer feeding the head, the loss's KL and padding, the CVAE's two
modes, torchvision weight files, parameter groups, presets, bf16 and channels_last, and that it learns."""

import math
import re

import pytest
import torch

from act import ACT, PRESETS, ACTConfig, ResNet18, kl_divergence, make_config

H, W = 32, 40


def make_batch(cfg: ACTConfig, batch_size: int = 2, height: int = H, width: int = W, n_pad: int = 3) -> dict:
    """Random normalized qpos and actions, images in [0, 1], the last n_pad steps of each chunk padding."""
    is_pad = torch.zeros(batch_size, cfg.chunk_size, dtype=torch.bool)
    is_pad[:, cfg.chunk_size - n_pad:] = True
    return {"qpos": torch.randn(batch_size, cfg.state_dim),
            "images": torch.rand(batch_size, cfg.n_cameras, 3, height, width),
            "action": torch.randn(batch_size, cfg.chunk_size, cfg.action_dim),
            "is_pad": is_pad}


def seeded_loss(model: ACT, batch: dict, seed: int = 0) -> dict:
    torch.manual_seed(seed)  # the same posterior noise eps for every call
    return model.loss(batch)


@pytest.mark.parametrize("n_cameras,shared", [(1, False), (1, True), (3, False), (3, True)])
def test_shapes(n_cameras, shared):
    torch.manual_seed(0)
    cfg = make_config("tiny", n_cameras=n_cameras, shared_backbone=shared)
    model = ACT(cfg)
    batch = make_batch(cfg)
    a_hat, (mu, logvar) = model(batch["qpos"], batch["images"], batch["action"], batch["is_pad"])
    assert a_hat.shape == (2, 10, 16)
    assert mu.shape == logvar.shape == (2, cfg.latent_dim)
    a_hat, latent = model(batch["qpos"], batch["images"])
    assert a_hat.shape == (2, 10, 16) and latent is None
    losses = model.loss(batch)
    assert set(losses) == {"loss", "l1", "kl"} and all(v.shape == () for v in losses.values())
    model.eval()
    assert model.predict(batch["images"], batch["qpos"]).shape == (2, 10, 16)
    assert model.predict(torch.rand(2, n_cameras, 3, 48, 64), batch["qpos"]).shape == (2, 10, 16)  # any image size

    assert len(model.backbones) == (1 if shared else n_cameras)
    weights = [backbone.conv1.weight for backbone in model.backbones]
    assert len({id(w) for w in weights}) == len(weights)
    assert all(not torch.equal(weights[0], w) for w in weights[1:])


def test_wrong_input_shapes_are_refused():
    cfg = make_config("tiny", n_cameras=2)
    model = ACT(cfg)
    batch = make_batch(cfg)
    with pytest.raises(ValueError, match="images"):
        model(batch["qpos"], batch["images"][:, :1])
    with pytest.raises(ValueError, match="actions"):
        model(batch["qpos"], batch["images"], batch["action"][:, :5], batch["is_pad"][:, :5])


def changes_output(model: ACT, module: torch.nn.Module, batch: dict) -> bool:
    before = model.predict(batch["images"], batch["qpos"])
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.5 * torch.randn_like(p))
    return not torch.allclose(before, model.predict(batch["images"], batch["qpos"]))


def test_every_decoder_layer_and_the_head_shape_the_output():
    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=1, dec_layers=3)).eval()
    batch = make_batch(model.cfg)
    assert changes_output(model, model.decoder.layers[-1], batch)  # the reference code's first-layer bug fails this
    assert changes_output(model, model.decoder.layers[0], batch)
    assert changes_output(model, model.action_head, batch)


def test_kl_is_zero_when_the_posterior_is_the_prior():
    zeros = torch.zeros(3, 32)
    assert kl_divergence(zeros, zeros).item() == 0.0
    assert kl_divergence(torch.ones(3, 32), zeros).item() == pytest.approx(16.0)  # 0.5 * mu^2 per dim
    assert kl_divergence(zeros, torch.full((3, 32), math.log(2.0))).item() > 0

    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=1))
    with torch.no_grad():
        model.latent_proj.weight.zero_()
        model.latent_proj.bias.zero_()
    losses = model.loss(make_batch(model.cfg))
    assert losses["kl"].item() == 0.0
    assert losses["loss"].item() == losses["l1"].item()


def test_padded_steps_do_not_change_the_loss():
    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=1))
    batch = make_batch(model.cfg, n_pad=4)
    other = dict(batch, action=batch["action"].clone())
    other["action"][batch["is_pad"]] += 100.0
    reference = seeded_loss(model, batch)
    changed = seeded_loss(model, other)
    for key in ("loss", "l1", "kl"):
        assert torch.equal(reference[key], changed[key]), key
    other["action"][~batch["is_pad"]] += 1.0  # the control: real steps do count
    assert not torch.equal(reference["l1"], seeded_loss(model, other)["l1"])


def test_l1_is_the_mean_over_real_steps():
    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=1))
    batch = make_batch(model.cfg, n_pad=4)
    torch.manual_seed(0)
    a_hat, _ = model(batch["qpos"], batch["images"], batch["action"], batch["is_pad"])
    valid = ~batch["is_pad"]
    expected = (a_hat - batch["action"]).abs()[valid].mean()
    assert seeded_loss(model, batch)["l1"].item() == pytest.approx(expected.item(), rel=1e-6)


def test_inference_uses_z_zero_and_training_the_posterior():
    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=2)).eval()
    batch = make_batch(model.cfg)
    first = model.predict(batch["images"], batch["qpos"])
    torch.manual_seed(123)
    assert torch.equal(first, model.predict(batch["images"], batch["qpos"]))
    assert torch.equal(first, model(batch["qpos"], batch["images"])[0])

    model.train()
    torch.manual_seed(1)
    a1, (mu1, _) = model(batch["qpos"], batch["images"], batch["action"], batch["is_pad"])
    torch.manual_seed(1)
    a2, (mu2, _) = model(batch["qpos"], batch["images"], -batch["action"], batch["is_pad"])
    assert not torch.allclose(mu1, mu2) and not torch.allclose(a1, a2)  # z is read from the actions
    other = dict(batch, action=-batch["action"])
    assert seeded_loss(model, batch)["kl"] != seeded_loss(model, other)["kl"]


def randomized_resnet_file(path, seed: int = 1) -> dict:
    """A torchvision-style resnet18 state dict with random values, an fc head and a num_batches_tracked counter."""
    torch.manual_seed(seed)
    state = {k: torch.rand_like(v) + 0.5 for k, v in ResNet18().state_dict().items()}
    state["fc.weight"], state["fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
    state["bn1.num_batches_tracked"] = torch.tensor(7)
    torch.save(state, path)
    return state


def test_load_backbone_reads_a_torchvision_file(tmp_path):
    path = tmp_path / "resnet18.pth"
    state = randomized_resnet_file(path)
    model = ACT(make_config("tiny", n_cameras=2, backbone_norm="frozen_bn", backbone_width=64))
    model.load_backbone(str(path))
    for backbone in model.backbones:
        loaded = backbone.state_dict()
        assert set(loaded) == set(state) - {"fc.weight", "fc.bias", "bn1.num_batches_tracked"}
        assert all(torch.equal(loaded[k], state[k]) for k in loaded)


def test_load_backbone_refuses_bad_files(tmp_path):
    state = randomized_resnet_file(tmp_path / "good.pth")
    model = ACT(make_config("tiny", n_cameras=1, backbone_norm="frozen_bn", backbone_width=64))
    cases = {
        "missing.pth": ({k: v for k, v in state.items() if k != "layer4.1.bn2.bias"}, "layer4.1.bn2.bias"),
        "shape.pth": (dict(state, **{"conv1.weight": torch.zeros(64, 3, 3, 3)}), "conv1.weight"),
        "extra.pth": (dict(state, **{"layer5.0.conv1.weight": torch.zeros(1)}), "layer5.0.conv1.weight"),
        "list.pth": ([torch.zeros(1)], "not a state dict"),
    }
    for name, (content, _) in cases.items():
        torch.save(content, tmp_path / name)
    (tmp_path / "garbage.pth").write_bytes(b"these bytes are no checkpoint")
    cases["garbage.pth"] = (None, "cannot read")
    cases["absent.pth"] = (None, "cannot read")
    before = model.backbones[0].conv1.weight.clone()
    for name, (_, words) in cases.items():
        path = str(tmp_path / name)
        with pytest.raises(ValueError, match=re.escape(path)) as error:
            model.load_backbone(path)
        assert words in str(error.value), name
    assert torch.equal(before, model.backbones[0].conv1.weight)  # nothing half-loaded


def test_a_narrower_backbone_keeps_resnet18s_layers_and_refuses_a_full_width_file(tmp_path):
    narrow, full = ResNet18("group_norm", 16), ResNet18("group_norm")
    assert list(narrow.state_dict()) == list(full.state_dict())  # the same layers, by torchvision's names
    shapes = {k: v.shape for k, v in narrow.state_dict().items()}
    assert shapes["conv1.weight"] == (16, 3, 7, 7) and shapes["layer4.1.conv2.weight"] == (128, 128, 3, 3)
    assert narrow.channels == 128 and narrow(torch.rand(2, 3, 64, 64)).shape == (2, 128, 2, 2)
    model = ACT(make_config("tiny", n_cameras=2, backbone_norm="frozen_bn", backbone_width=32))
    assert model.input_proj.in_channels == 256
    assert model.predict(torch.rand(1, 2, 3, 24, 32), torch.zeros(1, 14)).shape == (1, model.cfg.chunk_size, 16)
    randomized_resnet_file(tmp_path / "resnet18.pth")
    with pytest.raises(ValueError, match=r"resnet18\.pth: a ResNet18 of width 64, .*backbone_width is 32.*"
                                         r"--backbone-width 64"):
        model.load_backbone(str(tmp_path / "resnet18.pth"))
    for width in (0, 8, 40):
        with pytest.raises(ValueError, match=f"backbone_width must be a positive multiple of 16.*got {width}"):
            make_config("tiny", backbone_width=width)


def test_param_groups_put_exactly_the_backbones_at_lr_backbone():
    cfg = make_config("tiny", n_cameras=2, lr=1e-3, lr_backbone=1e-5, weight_decay=0.05)
    model = ACT(cfg)
    groups = model.param_groups()
    by_lr = {g["lr"]: {id(p) for p in g["params"]} for g in groups}
    assert set(by_lr) == {1e-3, 1e-5} and all(g["weight_decay"] == 0.05 for g in groups)
    assert by_lr[1e-5] == {id(p) for p in model.backbones.parameters()}
    assert by_lr[1e-3] | by_lr[1e-5] == {id(p) for p in model.parameters()}
    assert not by_lr[1e-3] & by_lr[1e-5]
    torch.optim.AdamW(groups)  # AdamW takes them as they are


def test_presets_and_make_config():
    paper = PRESETS["paper"]
    assert (paper.lr, paper.batch_size, paper.enc_layers, paper.dec_layers, paper.dim_feedforward, paper.hidden_dim,
            paper.nheads, paper.chunk_size, paper.kl_weight, paper.dropout, paper.latent_dim) == \
        (2e-5, 16, 4, 7, 3200, 512, 8, 45, 10.0, 0.1, 32)
    assert (paper.state_dim, paper.action_dim, paper.lr_backbone, paper.shared_backbone) == (14, 16, 1e-5, False)
    assert make_config("cpu").chunk_size == 45 and make_config("cpu").batch_size == 8
    tiny = make_config("tiny")
    assert (tiny.hidden_dim, tiny.dim_feedforward, tiny.enc_layers, tiny.dec_layers, tiny.nheads, tiny.chunk_size,
            tiny.batch_size) == (32, 64, 1, 1, 2, 10, 4)

    changed = make_config("paper", chunk_size=100, shared_backbone=True)
    assert changed.chunk_size == 100 and changed.shared_backbone and PRESETS["paper"].chunk_size == 45
    with pytest.raises(ValueError, match="'huge'.*paper"):
        make_config("huge")
    with pytest.raises(ValueError, match="chunk_sise.*chunk_size"):
        make_config("tiny", chunk_sise=5)
    with pytest.raises(ValueError, match="nheads"):
        make_config("tiny", nheads=5)


def test_bf16_autocast_and_channels_last():
    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=2))
    batch = make_batch(model.cfg)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        losses = model.loss(batch)
    assert all(v.dtype == torch.float32 and torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert model.backbones[0].conv1.weight.grad is not None

    model.eval()
    expected = model.predict(batch["images"], batch["qpos"])
    model.to(memory_format=torch.channels_last)
    hwc = batch["images"].permute(0, 1, 3, 4, 2).contiguous()  # as camera frames arrive
    images = hwc.permute(0, 1, 4, 2, 3)  # (B, n, 3, H, W) view whose camera slices are laid out channels_last
    assert torch.allclose(model.predict(images, batch["qpos"]), expected, atol=1e-4)


def test_state_dict_round_trip():
    torch.manual_seed(0)
    model = ACT(make_config("tiny", n_cameras=1)).eval()
    state = model.state_dict()
    assert not any("pixel_" in k or "cvae_pos" in k for k in state)  # constants are rebuilt, not stored
    copy = ACT(make_config("tiny", n_cameras=1)).eval()
    copy.load_state_dict(state)
    batch = make_batch(model.cfg)
    assert torch.equal(model.predict(batch["images"], batch["qpos"]), copy.predict(batch["images"], batch["qpos"]))


def test_tiny_act_overfits_four_samples():
    torch.manual_seed(0)
    cfg = make_config("tiny", n_cameras=1)
    model = ACT(cfg)
    batch = make_batch(cfg, batch_size=4, n_pad=0)
    t = torch.linspace(0, 1, cfg.chunk_size)[None, :, None]
    freq, phase = 0.25 + 1.5 * torch.rand(4, 1, cfg.action_dim), 2 * math.pi * torch.rand(4, 1, cfg.action_dim)
    batch["action"] = torch.sin(2 * math.pi * freq * t + phase)  # smooth chunks, like joint trajectories
    optimizer = torch.optim.AdamW(model.param_groups(), fused=True)
    errors = []
    for step in range(1, 301):
        model.train()
        losses = model.loss(batch)
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
        if step % 25 == 0:
            model.eval()
            errors.append((model.predict(batch["images"], batch["qpos"]) - batch["action"]).abs().mean().item())
            if errors[-1] < 0.1:
                break
    assert errors[-1] < 0.1, errors
    assert errors[0] > 0.2  # it did have something to learn


def test_group_norm_backbone_trains_from_scratch_and_refuses_batch_norm_weights(tmp_path):
    cfg = make_config("cpu", n_cameras=1)
    assert cfg.backbone_norm == "group_norm" and PRESETS["paper"].backbone_norm == "frozen_bn"
    model = ACT(make_config("tiny", n_cameras=1, backbone_norm="group_norm"))
    norms = [m for m in model.backbones[0].modules() if isinstance(m, torch.nn.GroupNorm)]
    assert len(norms) == 20 and all(m.weight.requires_grad for m in norms)  # every conv normalized, and learned
    path = tmp_path / "imagenet.pth"
    randomized_resnet_file(path)
    with pytest.raises(ValueError, match="batch-norm ResNet18.*--backbone-norm frozen_bn"):
        model.load_backbone(str(path))
    with pytest.raises(ValueError, match="backbone_norm"):
        make_config("tiny", backbone_norm="layer_norm")
