"""Diffusion Policy: the noise schedule, DDPM's forward process and DDIM's update on hand-computed numbers, the
EMA of the weights, the U-Net's shapes, and a tiny model that learns towards two short episodes' chunks."""

import numpy as np
import pytest
import torch

from diffusion import (
    DiffusionPolicy,
    add_noise,
    ddim_step,
    ddim_timesteps,
    eps_from_sample,
    make_config,
    squared_cosine_alphas_cumprod,
)


def test_the_squared_cosine_schedule_on_two_levels():
    # alpha_bar(s) = cos((s + 0.008) / 1.008 * pi / 2)^2: 0.999845 at 0, 0.493767 at 1/2, 0 at 1
    # beta_0 = 1 - 0.493767 / 0.999845 = 0.506156; beta_1 = 1 - 0 / 0.493767 = 1, capped at 0.999
    acp = squared_cosine_alphas_cumprod(2)
    assert acp.dtype == torch.float64
    assert acp.tolist() == pytest.approx([1 - 0.5061564, (1 - 0.5061564) * 0.001], rel=1e-6)
    fifty = squared_cosine_alphas_cumprod(50)
    assert (fifty[1:] < fifty[:-1]).all() and 0.99 < fifty[0] < 1 and fifty[-1] < 1e-3


def test_the_forward_process_mixes_signal_and_noise_by_the_level():
    acp = torch.tensor([0.64, 0.36], dtype=torch.float64)
    x0, noise = torch.full((2, 3, 16), 0.5), torch.full((2, 3, 16), -1.0)
    x = add_noise(x0, noise, torch.tensor([0, 1]), acp)
    # level 0: 0.8 * 0.5 + 0.6 * -1 = -0.2; level 1: 0.6 * 0.5 + 0.8 * -1 = -0.5, per sample
    torch.testing.assert_close(x[0], torch.full((3, 16), -0.2))
    torch.testing.assert_close(x[1], torch.full((3, 16), -0.5))


def test_ddim_steps_are_deterministic_and_clip_the_clean_estimate():
    assert ddim_timesteps(50, 10) == [45, 40, 35, 30, 25, 20, 15, 10, 5, 0]
    assert ddim_timesteps(50, 1) == [0]
    acp = torch.tensor([0.81, 0.64], dtype=torch.float64)
    x, eps = torch.tensor([0.2]), torch.tensor([0.5])
    # from level 1 (abar 0.64) to level 0 (abar 0.81): x0 = (0.2 - 0.6 * 0.5) / 0.8 = -0.125,
    # x' = 0.9 * -0.125 + sqrt(0.19) * 0.5 = 0.1054449
    assert float(ddim_step(x, eps, 1, 0, acp)) == pytest.approx(0.1054449, abs=1e-6)
    # past the last level (t_prev < 0) abar is 1: the clean estimate itself
    assert float(ddim_step(x, eps, 1, -1, acp)) == pytest.approx(-0.125, abs=1e-6)
    # an estimate outside the actions' range [-1, 1] is clipped: x0 = 2 / 0.8 = 2.5 -> 1
    assert float(ddim_step(torch.tensor([2.0]), torch.tensor([0.0]), 1, -1, acp)) == 1.0


def test_a_predicted_clean_chunk_implies_the_noise_of_the_forward_process():
    acp = torch.tensor([0.64, 0.36], dtype=torch.float64)
    # level 1: x = 0.6 * 0.5 + 0.8 * -1 = -0.5; the noise that x0 0.5 implies is (-0.5 - 0.6 * 0.5) / 0.8 = -1
    assert float(eps_from_sample(torch.tensor([-0.5]), torch.tensor([0.5]), 1, acp)) == pytest.approx(-1.0)
    x0, noise = torch.rand(3, 16, 8) * 2 - 1, torch.randn(3, 16, 8)
    for t in (0, 1):
        x = add_noise(x0, noise, torch.full((3,), t), acp)
        torch.testing.assert_close(eps_from_sample(x, x0, t, acp), noise, atol=1e-5, rtol=0)


@pytest.mark.parametrize("prediction", ["epsilon", "sample"])
def test_each_prediction_trains_on_its_target_and_denoises_with_it(prediction, monkeypatch):
    """A U-Net that returns exactly what its prediction names (the noise drawn, or the clean chunk) has zero
    loss, and one that returns what the other names does not; from any start, DDIM driven by a U-Net that knows
    the clean chunk ends on it."""
    policy = tiny_policy(prediction=prediction)
    k = policy.cfg.chunk_size
    target = torch.linspace(-0.9, 0.9, 2 * k * 16).reshape(2, k, 16)
    images, qpos = torch.rand(2, 1, 3, 24, 32), torch.zeros(2, 14)
    drawn = {}
    real_randn_like = torch.randn_like

    def randn_like(x, **kw):
        drawn["noise"] = real_randn_like(x, **kw)
        return drawn["noise"]

    acp = policy.alphas_cumprod.float()

    def oracle(names):
        def unet(x, t, cond):  # (B, 16, k) in and out, as the U-Net
            x0 = target.transpose(1, 2)
            if names == "sample":
                return x0
            if "noise" in drawn:  # training: the noise the loss drew
                return drawn.pop("noise").transpose(1, 2)
            abar = acp[t].view(-1, 1, 1)  # inference: the noise that x at level t implies
            return (x - abar.sqrt() * x0) / (1 - abar).sqrt()
        return unet

    monkeypatch.setattr(torch, "randn_like", randn_like)
    batch = {"images": images, "qpos": qpos, "action": target, "is_pad": torch.zeros(2, k, dtype=torch.bool)}
    other = "sample" if prediction == "epsilon" else "epsilon"
    for net in (policy.net, policy.ema):
        monkeypatch.setattr(net.unet, "forward", oracle(prediction))
    assert float(policy.loss(batch)["loss"]) == pytest.approx(0.0, abs=1e-10)
    torch.testing.assert_close(policy.predict(images, qpos, noise=torch.randn(2, k, 16)), target, atol=1e-4, rtol=0)
    monkeypatch.setattr(policy.net.unet, "forward", oracle(other))
    assert float(policy.loss(batch)["loss"]) > 0.1
    with pytest.raises(ValueError, match="prediction must be one of"):
        make_config("tiny", prediction="velocity")


def tiny_policy(n_cameras: int = 1, **overrides) -> DiffusionPolicy:
    torch.manual_seed(0)
    return DiffusionPolicy(make_config("tiny", n_cameras=n_cameras, **overrides))


def test_the_ema_copies_first_then_follows_with_a_rising_decay_and_is_what_acts():
    policy = tiny_policy()
    weights = list(policy.net.parameters())
    images, qpos = torch.rand(1, 1, 3, 24, 32), torch.zeros(1, 14)
    noise = torch.randn(1, 8, 16)
    before = policy.predict(images, qpos, noise)
    with torch.no_grad():
        for p in weights:
            p.fill_(0.01)
    torch.testing.assert_close(policy.predict(images, qpos, noise), before)  # new weights, but the EMA acts
    policy.after_step()  # the first update: decay 1 - 1^-0.75 = 0, a copy
    assert all(torch.all(e == 0.01) for e in policy.ema.parameters())
    with torch.no_grad():
        for p in weights:
            p.fill_(0.03)
    policy.after_step()  # decay 1 - 2^-0.75 = 0.405396
    expected = 0.405396 * 0.01 + (1 - 0.405396) * 0.03
    assert all(torch.allclose(e, torch.full_like(e, expected)) for e in policy.ema.parameters())
    policy.after_step()  # decay 1 - 3^-0.75 = 0.561309, towards 0.03
    expected = 0.561309 * expected + (1 - 0.561309) * 0.03
    assert all(torch.allclose(e, torch.full_like(e, expected)) for e in policy.ema.parameters())
    assert int(policy.ema_updates) == 3 and "ema_updates" in policy.state_dict()
    assert not any(p.requires_grad for p in policy.ema.parameters())
    # the optimizer trains the net alone
    trained = {id(p) for group in policy.param_groups() for p in group["params"]}
    assert trained == {id(p) for p in weights}
    # late in training the decay stops at its ceiling, 0.9999 (1 - (1 + 10^6)^-0.75 would be 0.99997)
    policy.ema_updates.fill_(10**6)
    before = next(policy.ema.parameters()).detach().clone()
    with torch.no_grad():
        for p in weights:
            p.fill_(1.0)
    policy.after_step()
    torch.testing.assert_close(next(policy.ema.parameters()), 0.9999 * before + 0.0001 * 1.0)


def test_validation_judges_the_ema_weights_which_act():
    """In eval mode the loss is the EMA's (it picks policy_best.ckpt); in training it is the trained net's."""
    policy = tiny_policy()
    k = policy.cfg.chunk_size
    batch = {"images": torch.rand(2, 1, 3, 24, 32), "qpos": torch.randn(2, 14),
             "action": torch.rand(2, k, 16) * 2 - 1, "is_pad": torch.zeros(2, k, dtype=torch.bool)}

    def loss(train: bool) -> float:
        policy.train(train)
        torch.manual_seed(3)  # the same noise and diffusion steps
        with torch.no_grad():
            return float(policy.loss(batch)["loss"])

    ema_before, net_before = loss(False), loss(True)
    assert ema_before == pytest.approx(net_before)  # the EMA starts as a copy
    with torch.no_grad():
        for p in policy.net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    assert loss(False) == pytest.approx(ema_before, rel=1e-6)  # the EMA has not moved yet
    assert loss(True) != pytest.approx(net_before, rel=1e-3)


def test_shapes_padding_and_bad_input():
    policy = tiny_policy(n_cameras=2)
    B, k = 3, policy.cfg.chunk_size
    batch = {"images": torch.rand(B, 2, 3, 24, 32), "qpos": torch.randn(B, 14),
             "action": torch.rand(B, k, 16) * 2 - 1, "is_pad": torch.zeros(B, k, dtype=torch.bool)}
    losses = policy.loss(batch)
    assert losses["loss"].dim() == 0 and losses["loss"].dtype == torch.float32
    losses["loss"].backward()
    assert all(p.grad is not None for p in policy.net.unet.parameters())
    chunk = policy.predict(batch["images"], batch["qpos"])
    assert chunk.shape == (B, k, 16) and chunk.abs().max() <= 1.0
    # the loss averages the squared noise error over the non-padded steps only: with a predictor that says 0,
    # it is the mean square of the drawn noise there
    padded = {**batch, "is_pad": torch.zeros(B, k, dtype=torch.bool)}
    padded["is_pad"][:, -3:] = True
    policy.net.unet.forward = lambda x, t, cond: torch.zeros_like(x)
    torch.manual_seed(1)
    loss = float(policy.loss(padded)["loss"])
    torch.manual_seed(1)
    noise = torch.randn(B, k, 16)
    assert loss == pytest.approx(float((noise[:, :-3] ** 2).mean()), rel=1e-5)
    assert loss != pytest.approx(float((noise ** 2).mean()), rel=1e-3)
    with pytest.raises(ValueError, match=r"images must be \(B, 2, 3, H, W\)"):
        policy.predict(batch["images"][:, :1], batch["qpos"])
    with pytest.raises(ValueError, match="chunk_size 10 must be a multiple of 4"):
        make_config("tiny", chunk_size=10, down_dims=(16, 32, 64))  # halved twice
    with pytest.raises(ValueError, match="always use group norm"):
        make_config("tiny", backbone_norm="frozen_bn")
    with pytest.raises(ValueError, match="chunk_sise"):
        make_config("tiny", chunk_sise=8)
    assert make_config("paper").chunk_size == 64 and make_config("paper").inference_steps == 10


def test_a_tiny_policy_learns_towards_two_short_episodes_chunks():
    """Two episodes of four steps, each step with its own textured frame, its qpos (where the arms are) and its
    next chunk of the episode's actions. Training lowers the noise-prediction loss, and DDIM from fresh noise
    lands nearer the steps' chunks, on average, than it did untrained (in 400 steps not yet nearer each step's
    own chunk than the other episode's: a fit, not an overfit). The U-Net is widened to 64/128 channels: the `tiny`
    one's 16 channels learn too slowly for a check in 400 steps (its first resolution's features reach the
    output only through the halved one, as in the reference's U-Net)."""
    policy = tiny_policy(down_dims=(64, 128), n_groups=8)
    k, T = policy.cfg.chunk_size, 4
    s = 0.15 * torch.arange(T + k)[:, None]
    actions = torch.stack([0.8 * torch.sin(s + torch.arange(16) * 0.2),
                           -0.6 * torch.cos(2 * s + torch.arange(16) * 0.3)])  # (2 episodes, T + k, 16) in [-1, 1]
    chunks = torch.stack([actions[e, t:t + k] for e in range(2) for t in range(T)])  # (8, k, 16)
    qpos = torch.stack([actions[e, t, :14] for e in range(2) for t in range(T)])
    images = torch.rand(2 * T, 1, 3, 24, 32, generator=torch.Generator().manual_seed(0))

    def error() -> float:
        torch.manual_seed(2)
        return float((policy.predict(images, qpos) - chunks).abs().mean())

    untrained = error()
    optimizer = torch.optim.AdamW(policy.param_groups())
    batch = {"images": images.repeat(2, 1, 1, 1, 1), "qpos": qpos.repeat(2, 1), "action": chunks.repeat(2, 1, 1),
             "is_pad": torch.zeros(4 * T, k, dtype=torch.bool)}
    losses = []
    for _ in range(400):
        loss = policy.loss(batch)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.after_step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20]), (losses[:20], losses[-20:])
    trained = error()
    assert trained < 0.8 * untrained, (trained, untrained)


def test_the_schedule_survives_a_cast_to_bf16():
    policy = tiny_policy()
    policy.to(torch.bfloat16)
    assert policy.alphas_cumprod.dtype == torch.float64
    chunk = policy.predict(torch.rand(1, 1, 3, 24, 32, dtype=torch.bfloat16), torch.zeros(1, 14, dtype=torch.bfloat16))
    assert chunk.dtype == torch.float32 and torch.isfinite(chunk).all()


def test_the_unet_halves_the_chunk_and_joins_each_skip_on_the_way_up():
    cfg = make_config("cpu")  # channels 64, 128, 256
    unet = DiffusionPolicy(cfg).net.unet
    assert [type(d[2]).__name__ for d in unet.down] == ["Conv1d", "Conv1d", "Identity"]  # 64 -> 32 -> 16
    # up: the 256-channel state joined with the deepest skip (256), then 128 with the 128 one; the first
    # resolution's skip is not used
    assert [u[0].block1.conv.in_channels for u in unet.up] == [512, 256]
    assert [u[1].block2.conv.out_channels for u in unet.up] == [128, 64]
    seen = []
    for u in unet.up:
        u[0].register_forward_pre_hook(lambda m, args: seen.append(tuple(args[0].shape[1:])))
    out = unet(torch.randn(2, 16, 64), torch.tensor([3, 7]), torch.randn(2, unet.down[0][0].film[1].in_features - 64))
    assert out.shape == (2, 16, 64) and seen == [(512, 16), (256, 32)]
