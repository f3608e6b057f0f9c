"""Co-training: datasets, the mixture sampler, normalization, checkpoints, resume, learning, DDP, bad input."""

import dataclasses
import json
import os
import platform
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import cotrain
from cotrain import CheckpointError, EpisodeSet, Mixture, Pool, StepSampler, TrainConfig, norm_stats, train
from episodes import EpisodeError, EpisodeWriter

ROOT = Path(__file__).resolve().parents[1]
H, W = 24, 32


def write_episodes(folder: Path, n: int, T: int, *, base: bool, offset: float, seed0: int = 0,
                   cameras=("cam_high", "cam_left_wrist", "cam_right_wrist"), task: str = "synthetic",
                   sim: bool = True, base_noise: float = 0.0) -> Path:
    """n small episodes whose values are easy to tell apart: qpos and arm actions near `offset`."""
    rng = np.random.default_rng(seed0)
    for i in range(n):
        with EpisodeWriter(folder, cameras, sim=sim, attrs={"task": task, "seed": seed0 + i}) as w:
            phase = rng.uniform(0, 6)
            for t in range(T):
                s = np.sin(phase + 0.2 * t + np.arange(14) * 0.3)
                obs = {"qpos": (offset + 0.5 * s).astype(np.float32), "qvel": np.zeros(14, np.float32),
                       "effort": np.zeros(14, np.float32),
                       "images": {c: np.full((H, W, 3), (40 * t + 17 * k) % 255, np.uint8)
                                  for k, c in enumerate(cameras)}}
                action = np.concatenate([offset + 0.5 * np.sin(phase + 0.2 * (t + 1) + np.arange(14) * 0.3),
                                         [0.3 + 0.1 * s[0], 0.2 * s[1]] if base else [0.0, 0.0]])
                if base_noise:  # a measured base velocity: odometry noise on the smooth motion
                    action[14:] += rng.normal(0, base_noise, 2)
                w.add(obs, action)
        if not base:  # static ALOHA files have no /base_action at all
            with h5py.File(w.path, "a") as f:
                del f["base_action"]
    return folder


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    mobile = write_episodes(root / "mobile", 4, 30, base=True, offset=0.0, seed0=100, task="mobile_synthetic")
    static = write_episodes(root / "static", 3, 40, base=False, offset=5.0, seed0=900,
                            cameras=("cam_high", "cam_left_wrist", "cam_low", "cam_right_wrist"))
    return {"mobile": str(mobile), "static": str(static)}


def tiny_cfg(data, out, **kw) -> TrainConfig:
    base = dict(mobile=[data["mobile"]], static=[data["static"]], preset="tiny", steps=6, val_every=3,
                val_batches=2, workers=0, device="cpu", out=str(out))
    base.update(kw)
    return TrainConfig(**base)


def test_static_fraction_matches_static_prob_and_static_base_is_zero(data):
    mobile, static = EpisodeSet([data["mobile"]]), None
    static = EpisodeSet([data["static"]], mobile.cameras)
    assert static.cameras == mobile.cameras  # cam_low dropped
    stats = norm_stats(mobile)
    for p in (0.0, 0.3, 0.5, 1.0):
        ds = Mixture(Pool(mobile, np.arange(4)), Pool(static, np.arange(3)), stats, 10, (H, W), seed=0,
                     static_prob=p)
        items = [ds[n] for n in range(400)]
        frac = np.mean([bool(it["is_static"]) for it in items])
        assert abs(frac - p) < 0.06, (p, frac)
        for it in items:
            if it["is_static"]:
                # unnormalize: the base dims are exactly zero where not padding
                a = it["action"].numpy() * stats["action_std"] + stats["action_mean"]
                assert np.allclose(a[~it["is_pad"].numpy(), 14:], 0.0, atol=1e-5)
            assert it["images"].shape == (3, 3, H, W)
            assert it["images"].dtype == torch.uint8  # to_device makes floats in [0, 1] of them
    batch = torch.utils.data.default_collate(items[:2])
    images = cotrain.to_device(batch, torch.device("cpu"))["images"]
    assert images.dtype == torch.float32 and 0.0 < float(images.max()) <= 1.0
    torch.testing.assert_close(images, batch["images"].float() / 255.0)


def test_qpos_noise_perturbs_the_state_seen_not_the_targets(data):
    mobile = EpisodeSet([data["mobile"]])
    stats = norm_stats(mobile)
    clean = Mixture(Pool(mobile, np.arange(4)), None, stats, 10, (H, W), seed=0, static_prob=0.0)
    noisy = Mixture(Pool(mobile, np.arange(4)), None, stats, 10, (H, W), seed=0, static_prob=0.0, qpos_noise=0.05)
    a, b, again = clean[7], noisy[7], noisy[7]
    torch.testing.assert_close(a["action"], b["action"])  # the same sample, the same targets
    torch.testing.assert_close(a["images"], b["images"])
    diff = (b["qpos"] - a["qpos"]).numpy() * stats["qpos_std"]  # back in radians
    assert 0.01 < diff.std() < 0.1 and torch.equal(b["qpos"], again["qpos"])  # noise of that size, seeded by n


def test_stats_come_from_mobile_data_only(data, tmp_path):
    mobile = EpisodeSet([data["mobile"]])
    stats = norm_stats(mobile)
    q = np.concatenate(mobile.qpos)
    np.testing.assert_allclose(stats["qpos_mean"], q.mean(0), rtol=1e-5, atol=1e-6)
    assert abs(stats["qpos_mean"]).max() < 1.0  # static data sit near 5.0: they did not leak in
    train(tiny_cfg(data, tmp_path, steps=3, val_every=3))
    ckpt = torch.load(tmp_path / "policy_last.ckpt", weights_only=True)
    np.testing.assert_allclose(ckpt["stats"]["qpos_mean"].numpy(), stats["qpos_mean"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ckpt["stats"]["action_std"].numpy(), stats["action_std"], rtol=1e-5)
    assert ckpt["camera_names"] == ["cam_high", "cam_left_wrist", "cam_right_wrist"]
    assert ckpt["task"] == "mobile_synthetic" and ckpt["data_seeds"] == [100, 101, 102, 103]


def test_sampler_is_a_function_of_the_step():
    s = list(StepSampler(2, 4, batch=3, rank=1, world=2))
    # step 2 of rank 1 of 2 with batch 3: sample numbers (2*2+1)*3 ...
    assert s == [15, 16, 17, 21, 22, 23]


def test_split_is_on_mobile_episodes_only():
    train_eps, val_eps = cotrain.split_episodes(10, 0.9, seed=0)
    assert len(val_eps) == 1 and len(train_eps) == 9 and not set(train_eps) & set(val_eps)
    assert cotrain.split_episodes(1, 0.9, 0)[1].size == 0
    train_eps, val_eps = cotrain.split_episodes(10, 1.0, seed=0)  # all of them train: none held out
    assert len(train_eps) == 10 and val_eps.size == 0
    assert len(cotrain.split_episodes(10, 0.99, seed=0)[1]) == 1  # below 1, still one to validate on
    with pytest.raises(ValueError, match="train-ratio"):
        cotrain.split_episodes(10, 0.0, seed=0)


def test_checkpoint_round_trip_weights_only(data, tmp_path):
    train(tiny_cfg(data, tmp_path, steps=3, val_every=3))
    for name in ("policy_best.ckpt", "policy_last.ckpt"):
        ckpt = torch.load(tmp_path / name, weights_only=True)
        assert ckpt["kind"] == "act" and ckpt["step"] == 3
    policy = cotrain.load_policy(tmp_path / "policy_last.ckpt")
    model = cotrain.build_policy(torch.load(tmp_path / "policy_last.ckpt", weights_only=True)).eval()
    for a, b in zip(policy.model.state_dict().values(), model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    images = {c: np.full((H, W, 3), 90, np.uint8) for c in policy.camera_names}
    chunk = policy.act(images, np.zeros(14, np.float32))
    assert chunk.shape == (policy.chunk_size, 16) and np.all(np.isfinite(chunk))
    assert (tmp_path / "log.jsonl").exists() and (tmp_path / "curves.png").exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_resume_gives_the_same_next_losses(data, tmp_path):
    full = tmp_path / "full"
    train(tiny_cfg(data, full, steps=8, val_every=4, augment=True))
    part = tmp_path / "part"
    train(tiny_cfg(data, part, steps=4, val_every=4, augment=True))
    train(tiny_cfg(data, part, steps=8, val_every=4, augment=True, resume=True))

    def losses(folder):
        rows = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
        return [r["loss"] for r in rows]

    a, b = losses(full), losses(part)
    assert len(a) == len(b) == 8
    np.testing.assert_allclose(a, b, rtol=1e-5)


def test_cosine_schedule_warms_up_decays_and_resumes(data, tmp_path):
    cfg = TrainConfig(lr_schedule="cosine", warmup_steps=4)
    factors = [cotrain.lr_factor(cfg, s, 20) for s in range(20)]
    assert factors[:4] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert np.all(np.diff(factors[3:]) <= 0) and factors[-1] < 0.01
    assert cotrain.lr_factor(TrainConfig(), 7, 20) == 1.0

    full, part = tmp_path / "full", tmp_path / "part"
    train(tiny_cfg(data, full, steps=8, val_every=4, lr_schedule="cosine", warmup_steps=3, lr=1e-3))
    train(tiny_cfg(data, part, steps=4, val_every=4, lr_schedule="cosine", warmup_steps=3, lr=1e-3))
    train(tiny_cfg(data, part, steps=8, val_every=4, lr_schedule="cosine", warmup_steps=3, lr=1e-3, resume=True))
    logged = [[json.loads(line)["lr"] for line in (run / "log.jsonl").read_text().splitlines()] for run in (full, part)]
    expected = [1e-3 * cotrain.lr_factor(TrainConfig(lr_schedule="cosine", warmup_steps=3), s, 8) for s in range(8)]
    assert logged[0] == pytest.approx(expected) and logged[1] == pytest.approx(expected)


def test_cameras_pick_what_the_policy_sees(data, tmp_path):
    train(tiny_cfg(data, tmp_path / "a", steps=2, val_every=2, cameras=["cam_right_wrist", "cam_high"]))
    ckpt = torch.load(tmp_path / "a" / "policy_last.ckpt", weights_only=True)
    assert ckpt["camera_names"] == ["cam_right_wrist", "cam_high"] and ckpt["config"]["n_cameras"] == 2
    with pytest.raises(EpisodeError, match="episode_0.hdf5: lacks camera.*cam_top"):
        train(tiny_cfg(data, tmp_path / "b", cameras=["cam_top"]))


def test_tiny_act_overfits_two_short_episodes(tmp_path):
    folder = write_episodes(tmp_path / "two", 2, 12, base=True, offset=0.0)
    cfg = TrainConfig(mobile=[str(folder)], preset="tiny", steps=250, val_every=250, val_batches=1,
                      train_ratio=1.0, workers=0, device="cpu", lr=1e-3, lr_backbone=1e-3, out=str(tmp_path / "run"))
    train(cfg)
    rows = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    first, last = np.mean([r["l1"] for r in rows[:10]]), np.mean([r["l1"] for r in rows[-10:]])
    assert last < 0.2 and last < 0.3 * first, (first, last)


def test_pretrain_steps_use_static_then_mobile(data, tmp_path):
    train(tiny_cfg(data, tmp_path, steps=3, pretrain_steps=3, val_every=3))
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["static_frac"] for r in rows] == [1.0] * 3 + [0.0] * 3


def test_epochs_set_the_steps_from_the_samples_drawn_from(data, tmp_path):
    """3 training episodes of 30 mobile steps, 3 of 40 static ones, 16 samples a step."""
    def steps_run(out, **kw) -> tuple[int, int]:
        train(tiny_cfg(data, tmp_path / out, epochs=0.5, batch_size=16, train_ratio=0.75, val_every=100, **kw))
        rows = (tmp_path / out / "log.jsonl").read_text().splitlines()
        return len(rows), json.loads((tmp_path / out / "config.json").read_text())["steps"]

    assert steps_run("cotrained", static_prob=0.5) == (7, 7)  # ceil(0.5 (90 + 120) / 16)
    assert steps_run("mobile_only", static_prob=0.0) == (3, 3)  # ceil(0.5 90 / 16): static data not drawn from
    assert steps_run("pretrained", pretrain_steps=2) == (5, 3)  # after pretraining, mobile only
    with pytest.raises(ValueError, match="--epochs"):
        train(tiny_cfg(data, tmp_path / "bad", epochs=-1))


def test_bad_input_names_the_file(data, tmp_path):
    with pytest.raises(EpisodeError, match="missing"):
        train(tiny_cfg(data, tmp_path / "a", mobile=[str(tmp_path / "missing")]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(EpisodeError, match="empty"):
        train(tiny_cfg(data, tmp_path / "b", mobile=[str(tmp_path / "empty")]))
    # an episode whose /action has another width
    odd = write_episodes(tmp_path / "odd", 1, 10, base=True, offset=0.0)
    with h5py.File(odd / "episode_0.hdf5", "a") as f:
        del f["action"]
        f["action"] = np.zeros((10, 12), np.float32)
    with pytest.raises(EpisodeError, match="episode_0.hdf5.*action"):
        train(tiny_cfg(data, tmp_path / "c", mobile=[data["mobile"], str(odd)]))
    # a static folder without the mobile data's cameras
    one_cam = write_episodes(tmp_path / "one_cam", 1, 10, base=False, offset=5.0, cameras=("cam_high",))
    with pytest.raises(EpisodeError, match="cam_left_wrist"):
        train(tiny_cfg(data, tmp_path / "d", static=[str(one_cam)]))
    # checkpoints: corrupted, of another kind, not one at all
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="bad.ckpt"):
        cotrain.load_policy(bad)
    run = tmp_path / "e"
    train(tiny_cfg(data, run, steps=3, val_every=3))
    ckpt = torch.load(run / "policy_last.ckpt", weights_only=True)
    ckpt["kind"] = "diffusion"
    torch.save(ckpt, tmp_path / "other.ckpt")
    with pytest.raises(CheckpointError, match="other.ckpt.*diffusion"):
        cotrain.load_policy(tmp_path / "other.ckpt")
    with pytest.raises(CheckpointError, match="nothing.ckpt"):
        cotrain.load_policy(tmp_path / "nothing.ckpt")
    out = subprocess.run([sys.executable, "cotrain.py", "--mobile", str(tmp_path / "missing"), "--preset", "tiny",
                          "--out", str(tmp_path / "f")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "missing" in out.stderr and "Traceback" not in out.stderr


def test_torchrun_two_cpu_processes_write_one_checkpoint(data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "cotrain.py",
           "--mobile", data["mobile"], "--static", data["static"], "--preset", "tiny", "--steps", "4",
           "--val-every", "4", "--val-batches", "1", "--workers", "0", "--device", "cpu", "--out", str(out)]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir() if p.suffix == ".ckpt") == ["policy_best.ckpt", "policy_last.ckpt"]
    ckpt = torch.load(out / "policy_last.ckpt", weights_only=True)
    assert ckpt["step"] == 4
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert len(rows) == 4  # one log, written by rank 0


def test_the_stops_arms_reached_from_are_the_parking_error_widened_by_the_push(tmp_path):
    """evaluate.py's parking yardstick comes from this: a push left out would call stops inside the arms'
    demonstrated range outside it."""
    folder = write_episodes(tmp_path / "mobile", 3, 12, base=True, offset=0.0)
    for i, attrs in enumerate(({"park_error": [0.01, 0.02, 0.03], "park_push": [0.02, 0.08, 0.1]},
                               {"park_error": [0.0, 0.0, 0.0], "park_push": [0.02, 0.08, 0.1]},
                               {"park_error": [0.02, 0.04, 0.06]})):  # recorded before pushes existed
        with h5py.File(folder / f"episode_{i}.hdf5", "a") as f:
            f.attrs.update(attrs)
    ds = EpisodeSet([str(folder)])
    assert ds.park_errors == [pytest.approx((0.03, 0.10, 0.13)), pytest.approx((0.02, 0.08, 0.1)),
                              pytest.approx((0.02, 0.04, 0.06))]


def test_partial_episodes_are_skipped(tmp_path, capsys):
    folder = write_episodes(tmp_path / "mobile", 3, 12, base=True, offset=0.0)
    with h5py.File(folder / "episode_1.hdf5", "a") as f:  # as teleop.py marks an episode a fault cut short
        f.attrs["partial"] = True
        f.attrs["fault"] = "camera cam_high (/dev/CAM_HIGH): no new frame for 0.51 s"
    ds = EpisodeSet([str(folder)])
    assert [p.name for p in ds.paths] == ["episode_0.hdf5", "episode_2.hdf5"] and len(ds.qpos) == 2
    assert "skipping 1 partial episode (" in capsys.readouterr().err
    for name in ("episode_0.hdf5", "episode_2.hdf5"):
        with h5py.File(folder / name, "a") as f:
            f.attrs["partial"] = True
    with pytest.raises(EpisodeError, match="every episode is partial"):
        EpisodeSet([str(folder)])


def test_smooth_base_is_a_centred_average_that_keeps_its_ends():
    x = np.array([[0.0, 1.0], [0.0, 1.0], [6.0, 1.0], [0.0, 1.0], [0.0, 1.0]], np.float32)
    y = cotrain.smooth_base(x, 3)
    np.testing.assert_allclose(y[:, 0], [0, 2, 2, 2, 0])  # centred: the spike spreads to both neighbours
    np.testing.assert_allclose(y[:, 1], 1.0)  # a constant speed stays itself at the ends (not 2/3 of it)
    np.testing.assert_array_equal(cotrain.smooth_base(x, 1), x)
    with pytest.raises(ValueError, match="--base-smoothing must be an odd window"):
        cotrain.smooth_base(x, 4)


def test_a_robots_measured_base_velocity_is_smoothed_before_labels_and_stats(tmp_path):
    real = write_episodes(tmp_path / "real", 2, 60, base=True, offset=0.0, sim=False, base_noise=0.2)
    sim = write_episodes(tmp_path / "sim", 2, 60, base=True, offset=0.0, sim=True, base_noise=0.2)
    raw = EpisodeSet([str(real)])
    smoothed = EpisodeSet([str(real)], base_smoothing=5)
    for a, b in zip(raw.action, smoothed.action, strict=True):
        np.testing.assert_array_equal(a[:, :14], b[:, :14])  # the arms' targets are left alone
        np.testing.assert_allclose(b[:, 14:], cotrain.smooth_base(a[:, 14:], 5))
        assert np.abs(np.diff(b[:, 14:], axis=0)).mean() < 0.5 * np.abs(np.diff(a[:, 14:], axis=0)).mean()
    for a, b in zip(EpisodeSet([str(sim)]).action, EpisodeSet([str(sim)], base_smoothing=5).action, strict=True):
        np.testing.assert_array_equal(a, b)  # sim labels are the sim's own: not smoothed
    # train() smooths by default: the checkpoint's base statistics are the smoothed labels'
    out = tmp_path / "run"
    train(TrainConfig(mobile=[str(real)], preset="tiny", steps=1, val_every=1, val_batches=1, workers=0,
                      device="cpu", out=str(out), train_ratio=1.0))
    stats = torch.load(out / "policy_last.ckpt", weights_only=True)["stats"]
    np.testing.assert_allclose(stats["action_std"][14:].numpy(), norm_stats(smoothed)["action_std"][14:], rtol=1e-5)
    assert (stats["action_std"][14:].numpy() < norm_stats(raw)["action_std"][14:]).all()
    with pytest.raises(ValueError, match="--base-smoothing"):
        EpisodeSet([str(real)], base_smoothing=0)


def test_training_keeps_freed_memory_for_reuse():
    """With the allocator told to keep what is freed, a large freed buffer stays resident; by default glibc
    unmaps it at once. Wrong mallopt parameters leave the default and fail this."""
    probe = textwrap.dedent("""
        import sys
        import cotrain
        def rss_kb():
            return int(next(l for l in open("/proc/self/status") if l.startswith("VmRSS")).split()[1])
        if sys.argv[1] == "keep":
            assert cotrain.keep_freed_memory()
        before = rss_kb()
        buf = b"\x01" * (256 * 2**20)  # every page written
        del buf
        print(rss_kb() - before)
    """)
    if sys.platform != "linux" or platform.libc_ver()[0] != "glibc":
        pytest.skip("needs Linux with glibc")
    grown = {mode: int(subprocess.run([sys.executable, "-c", probe, mode], capture_output=True, text=True,
                                      check=True, cwd=Path(__file__).parent.parent).stdout)
             for mode in ("default", "keep")}
    assert grown["default"] < 64 * 1024, grown   # unmapped on free
    assert grown["keep"] > 200 * 1024, grown     # kept for the next step


def test_precision_auto_is_bf16_only_where_the_hardware_computes_it(monkeypatch):
    cpu = torch.device("cpu")
    assert cotrain.use_bf16("bf16", cpu) and not cotrain.use_bf16("fp32", cpu)
    for avx512_bf16, amx, expected in ((False, False, False), (True, False, True), (False, True, True)):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v)
        assert cotrain.use_bf16("auto", cpu) is expected
    assert not cotrain.use_bf16("auto", torch.device("mps"))
    with pytest.raises(ValueError, match="--precision must be one of auto, bf16, fp32, got 'fp16'"):
        cotrain.use_bf16("fp16", cpu)
    assert cotrain.parse_args(["--mobile", "d", "--bf16"]).precision == "bf16"  # the older flag
    assert cotrain.parse_args(["--mobile", "d"]).precision == "auto"


def test_the_precision_is_honoured_and_logged_and_the_allocator_set_once(data, tmp_path, monkeypatch, capsys):
    calls, autocasts, real_autocast = [], [], torch.autocast

    class FakeLibc:
        def mallopt(self, param, value):
            calls.append(param)
            return 1

    def autocast(device_type, dtype=None, enabled=True):
        autocasts.append(enabled)
        return real_autocast(device_type, dtype=dtype, enabled=enabled)

    monkeypatch.setattr(cotrain, "_kept_freed_memory", None)
    monkeypatch.setattr(cotrain.ctypes, "CDLL", lambda name: FakeLibc())
    monkeypatch.setattr(cotrain.torch, "autocast", autocast)
    for precision in ("fp32", "bf16"):
        autocasts.clear()
        train(tiny_cfg(data, tmp_path / precision, steps=2, val_every=2, precision=precision))
        assert set(autocasts) == {precision == "bf16"}  # every training and validation pass
    err = capsys.readouterr().err
    assert "precision fp32 (--precision fp32)" in err and "precision bf16 autocast (--precision bf16)" in err
    assert err.count("allocator: glibc keeps freed memory") == 2
    assert sorted(calls) == [-4, -1]  # M_MMAP_MAX and M_TRIM_THRESHOLD, once for both runs


def test_bf16_inference_gives_the_fp32_actions_within_a_tolerance(data, tmp_path):
    train(tiny_cfg(data, tmp_path, steps=20, val_every=20, precision="fp32"))
    fp32 = cotrain.load_policy(tmp_path / "policy_last.ckpt")
    bf16 = cotrain.load_policy(tmp_path / "policy_last.ckpt", precision="bf16")
    assert next(bf16.model.parameters()).dtype == torch.bfloat16
    rng = np.random.default_rng(0)
    std = fp32.stats["action_std"]
    for _ in range(3):
        images = {c: rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for c in fp32.camera_names}
        qpos = rng.normal(size=14).astype(np.float32)
        a, b = fp32.act(images, qpos), bf16.act(images, qpos)
        assert b.dtype == np.float32 and not np.array_equal(a, b)  # bf16 did run
        error = np.abs(a - b) / std  # in units of each action's spread over the demonstrations
        assert error.max() < 0.05, error.max(axis=0)


def test_diffusions_action_range_holds_the_static_actions_it_trains_on(data, tmp_path):
    """The static episodes' arm actions sit near 5, the mobile ones' near 0: in the mobile range alone they
    would be targets near 20 in Diffusion's [-1, 1]. Co-trained, the range covers them; without static
    samples drawn it is the mobile one; ACT's mean and std stay the mobile task's."""
    mobile, static = EpisodeSet([data["mobile"]]), EpisodeSet([data["static"]])
    train(tiny_cfg(data, tmp_path / "co", policy="diffusion", steps=2, val_every=2))
    stats = {k: v.numpy() for k, v in torch.load(tmp_path / "co" / "policy_last.ckpt", weights_only=True)
             ["stats"].items()}
    both = np.concatenate(mobile.action + [np.c_[a[:, :14], np.zeros((len(a), 2))] for a in static.action])
    np.testing.assert_allclose(stats["action_min"], both.min(0) - 1e-4, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["action_max"], both.max(0) + 1e-4, rtol=1e-5, atol=1e-6)
    mix = Mixture(Pool(mobile, np.arange(len(mobile))), Pool(static, np.arange(len(static))), stats, 8, (H, W),
                  0, 0.5, action_norm="minmax")
    items = [mix[n] for n in range(40)]
    assert any(bool(it["is_static"]) for it in items)
    assert max(float(it["action"].abs().max()) for it in items) <= 1.0
    for name, kw in (("mobile_only", dict(policy="diffusion", static_prob=0.0)), ("act", dict(policy="act"))):
        train(tiny_cfg(data, tmp_path / name, steps=2, val_every=2, **kw))
        got = torch.load(tmp_path / name / "policy_last.ckpt", weights_only=True)["stats"]
        for key, want in norm_stats(mobile).items():
            np.testing.assert_allclose(got[key].numpy(), want, rtol=1e-5, atol=1e-6, err_msg=f"{name} {key}")


def test_static_range_clip_keeps_the_mobile_range_and_clips_the_static_targets_into_it(data, tmp_path,
                                                                                        monkeypatch):
    """The ablation of the widened range: the checkpoint keeps the mobile task's range, and the static
    samples the training draws (arm actions near 5, targets near 20 in that range) are clipped to [-1, 1]
    while the mobile ones are untouched; ACT, which has no such range, refuses the flag."""
    mobile = EpisodeSet([data["mobile"]])
    made = []

    class Seen(Mixture):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            made.append(self)

    monkeypatch.setattr(cotrain, "Mixture", Seen)
    train(tiny_cfg(data, tmp_path / "clip", policy="diffusion", static_range="clip", steps=2, val_every=2))
    got = torch.load(tmp_path / "clip" / "policy_last.ckpt", weights_only=True)["stats"]
    for key in ("action_min", "action_max"):
        np.testing.assert_allclose(got[key].numpy(), norm_stats(mobile)[key], rtol=1e-5, atol=1e-6)
    items = [made[0][n] for n in range(40)]
    static_items = [it for it in items if it["is_static"]]
    mobile_items = [it for it in items if not it["is_static"]]
    assert static_items and mobile_items
    assert all(float(it["action"][~it["is_pad"], :14].min()) == 1.0 for it in static_items)  # all clipped at 1
    unclipped = Mixture(Pool(mobile, np.arange(len(mobile))), None, made[0].stats, 8, (H, W), 0, 0.0,
                        action_norm="minmax")
    assert float(unclipped[0]["action"].abs().max()) < 1.0  # mobile targets lie inside: clipping leaves them
    with pytest.raises(ValueError, match="static-range clip.*act"):
        train(tiny_cfg(data, tmp_path / "act", static_range="clip", steps=2, val_every=2))
    with pytest.raises(ValueError, match="--static-range must be one of"):
        train(tiny_cfg(data, tmp_path / "bad", policy="diffusion", static_range="crop", steps=2, val_every=2))


def test_the_prediction_flag_reaches_diffusion_and_act_refuses_it(data, tmp_path):
    """--prediction must change the model that trains (its checkpoint's config), not only the run's log; a
    policy without the field says which field it lacks."""
    args = ["--mobile", data["mobile"], "--preset", "tiny", "--steps", "2", "--val-every", "2", "--workers", "0",
            "--device", "cpu", "--out", str(tmp_path / "d"), "--policy", "diffusion", "--prediction", "sample"]
    train(cotrain.parse_args(args))
    ckpt = torch.load(tmp_path / "d" / "policy_last.ckpt", weights_only=True)
    assert ckpt["config"]["prediction"] == "sample" and ckpt["train_config"]["prediction"] == "sample"
    assert cotrain.load_policy(tmp_path / "d" / "policy_last.ckpt").model.cfg.prediction == "sample"
    act = cotrain.parse_args(args[:-4] + ["--out", str(tmp_path / "a"), "--prediction", "sample"])
    with pytest.raises(ValueError, match="unknown ACTConfig field.*prediction"):
        train(act)


def test_diffusion_trains_through_the_same_pipeline_and_acts_in_real_units(data, tmp_path):
    train(tiny_cfg(data, tmp_path, policy="diffusion", steps=4, val_every=2))
    ckpt = torch.load(tmp_path / "policy_last.ckpt", weights_only=True)
    assert ckpt["kind"] == "diffusion" and ckpt["augment"] is True  # the paper's augmentation, by default
    assert any(k.startswith("ema.") for k in ckpt["model"]) and int(ckpt["model"]["ema_updates"]) == 4
    policy = cotrain.load_policy(tmp_path / "policy_last.ckpt")
    assert policy.kind == "diffusion" and policy.action_norm == "minmax" and policy.chunk_size == 8
    images = {c: np.full((H, W, 3), 90, np.uint8) for c in policy.camera_names}
    chunk = policy.act(images, np.zeros(14, np.float32))
    # the same observation, the same chunk (its noise is seeded by the observation); another, another chunk
    np.testing.assert_array_equal(chunk, policy.act(images, np.zeros(14, np.float32)))
    assert not np.array_equal(chunk, policy.act(images, np.full(14, 0.1, np.float32)))
    # in real units: within the demonstrations' range (DDIM clips its estimate to [-1, 1])
    s = policy.stats
    assert chunk.shape == (8, 16)
    assert np.all(chunk >= s["action_min"] - 1e-5) and np.all(chunk <= s["action_max"] + 1e-5)
    bf16 = cotrain.load_policy(tmp_path / "policy_last.ckpt", precision="bf16")  # weights cast, same seeded noise
    error = np.abs(bf16.act(images, np.zeros(14, np.float32)) - chunk) / (s["action_max"] - s["action_min"])
    assert error.max() < 0.05, error.max(axis=0)  # a few hundredths of each action's demonstrated range


def test_action_normalizations_round_trip():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 16)).astype(np.float32)
    stats = {"action_mean": a.mean(0), "action_std": a.std(0), "action_min": a.min(0), "action_max": a.max(0)}
    scaled = cotrain.normalize_action(a, stats, "minmax")
    assert scaled.min() == pytest.approx(-1.0) and scaled.max() == pytest.approx(1.0)
    for how in ("minmax", "meanstd"):
        back = cotrain.unnormalize_action(cotrain.normalize_action(a, stats, how), stats, how)
        np.testing.assert_allclose(back, a, rtol=1e-5, atol=1e-5)


def test_vinn_trains_its_encoder_then_indexes_the_mobile_training_steps(data, tmp_path):
    train(tiny_cfg(data, tmp_path, policy="vinn", steps=3, val_every=3, train_ratio=0.75))
    ckpt = torch.load(tmp_path / "policy_last.ckpt", weights_only=True)
    cfg = ckpt["config"]
    assert ckpt["kind"] == "vinn" and 1 <= cfg["k"] <= cfg["max_k"]
    assert cfg["index_size"] == 3 * 30  # the 3 training episodes of the mobile task, every step; no static step
    policy = cotrain.load_policy(tmp_path / "policy_best.ckpt")
    assert policy.kind == "vinn" and policy.chunk_size == 10
    # a training step's own observation retrieves, with k = 1, its own next actions, in real units
    mobile = EpisodeSet([data["mobile"]])
    i = int(cotrain.split_episodes(len(mobile), 0.75, 0)[0][1])
    policy.model.cfg = dataclasses.replace(policy.model.cfg, k=1)
    for t in (0, 25):
        images = dict(zip(mobile.cameras, mobile.images(i, t), strict=True))
        expected = mobile.action[i][np.minimum(np.arange(t, t + 10), 29)]
        np.testing.assert_allclose(policy.act(images, mobile.qpos[i][t]), expected, rtol=1e-4, atol=1e-4)
    # bf16 runs the encoders in bf16 and keeps the index in float32: the retrieved chunk is still exact
    bf16 = cotrain.load_policy(tmp_path / "policy_best.ckpt", precision="bf16")
    assert bf16.model.index_actions.dtype == torch.float32
    assert next(bf16.model.encoders.parameters()).dtype == torch.bfloat16
    bf16.model.cfg = dataclasses.replace(bf16.model.cfg, k=1)
    images = dict(zip(mobile.cameras, mobile.images(i, 25), strict=True))
    expected = mobile.action[i][np.minimum(np.arange(25, 35), 29)]
    np.testing.assert_allclose(bf16.act(images, mobile.qpos[i][25]), expected, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="--train-ratio must leave at least one"):
        train(tiny_cfg(data, tmp_path / "all", policy="vinn", steps=1, val_every=1, train_ratio=1.0))


def test_a_checkpoint_for_other_cameras_is_named(data, tmp_path):
    train(tiny_cfg(data, tmp_path, steps=1, val_every=1))
    ckpt = torch.load(tmp_path / "policy_last.ckpt", weights_only=True)
    ckpt["camera_names"] = ckpt["camera_names"][:2]  # a model for three cameras, two named
    torch.save(ckpt, tmp_path / "cams.ckpt")
    with pytest.raises(CheckpointError, match="cams.ckpt.*2 camera names.*3 cameras"):
        cotrain.load_policy(tmp_path / "cams.ckpt")


def test_resuming_on_other_cameras_or_another_kind_is_refused_naming_the_checkpoint(data, tmp_path):
    """A resumed run must see what its weights were trained on: the same cameras in the same order, the same
    image size, the same policy kind (VINN rebuilds its index from the resumed run's frames)."""
    train(tiny_cfg(data, tmp_path, steps=2, val_every=2, cameras=["cam_high", "cam_left_wrist"]))
    for kw, expected in ((dict(cameras=["cam_high", "cam_right_wrist"]), r"cam_left_wrist.*cam_right_wrist"),
                         (dict(cameras=["cam_left_wrist", "cam_high"]), "cameras"),
                         (dict(cameras=["cam_high", "cam_left_wrist"], image_size=(12, 16)), r"image size.*12, 16"),
                         (dict(cameras=["cam_high", "cam_left_wrist"], policy="diffusion"), "'act' policy, not")):
        with pytest.raises(CheckpointError, match="policy_last.ckpt.*" + expected):
            train(tiny_cfg(data, tmp_path, steps=4, val_every=2, resume=True, **kw))
    train(tiny_cfg(data, tmp_path, steps=4, val_every=2, resume=True, cameras=["cam_high", "cam_left_wrist"]))
    assert torch.load(tmp_path / "policy_last.ckpt", weights_only=True)["step"] == 4


def test_augmentation_draws_once_for_all_cameras_of_a_sample():
    """The crop, rotation and colour jitter are one draw per sample: two cameras showing the same scene get the
    same transform (per-camera draws would break the views' agreement), and a new draw gives another."""
    y, x = np.mgrid[0:24, 0:32]
    img = np.stack([8 * x, 10 * y, 4 * (x + y)], axis=-1).astype(np.uint8)
    a, b, c = cotrain.augment_images([img, img, img[::-1].copy()], np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - img).mean() > 2  # it did transform
    other, _, _ = cotrain.augment_images([img, img, img], np.random.default_rng(1))
    assert np.abs(other.astype(int) - a).mean() > 2
    # another camera's image gets the transform that image alone gets from the same draw
    np.testing.assert_array_equal(c, cotrain.augment_images([img[::-1].copy()], np.random.default_rng(0))[0])


# -----------------------------------------------------------------------------
# refusals: nothing of an earlier run is lost, and bad settings stop at the command line


def test_a_run_folder_with_checkpoints_is_refused_unless_resume_or_overwrite(data, tmp_path):
    run = tmp_path / "run"
    train(tiny_cfg(data, run, steps=2, val_every=2))
    before = (run / "policy_last.ckpt").read_bytes()
    with pytest.raises(FileExistsError, match=r"would replace .*policy_last.ckpt.*--resume.*--overwrite"):
        train(tiny_cfg(data, run, steps=2, val_every=2, seed=1))
    assert (run / "policy_last.ckpt").read_bytes() == before  # untouched
    train(tiny_cfg(data, run, steps=2, val_every=2, seed=1, overwrite=True))
    assert (run / "policy_last.ckpt").read_bytes() != before
    rc = cotrain.main(["--mobile", data["mobile"], "--preset", "tiny", "--steps", "2", "--workers", "0",
                       "--out", str(run)])
    assert rc == 1


def test_resume_to_a_step_the_run_has_passed_is_refused(data, tmp_path):
    run = tmp_path / "run"
    train(tiny_cfg(data, run, steps=4, val_every=2))
    config = (run / "config.json").read_text()
    with pytest.raises(ValueError, match=r"has trained 4 steps, and --steps 3 ends at 3"):
        train(tiny_cfg(data, run, steps=3, val_every=2, resume=True))
    assert (run / "config.json").read_text() == config  # not rewritten to a run that never happened


@pytest.mark.parametrize("flags,expected", [
    (["--steps", "0"], "argument --steps: must be at least 1, got 0"),
    (["--steps", "-5"], "argument --steps: must be at least 1, got -5"),
    (["--image-size", "0", "0"], "argument --image-size: must be at least 1, got 0"),
    (["--batch-size", "0"], "argument --batch-size: must be at least 1"),
    (["--static-prob", "1.5"], "argument --static-prob: must be within [0, 1], got 1.5"),
    (["--train-ratio", "0"], "argument --train-ratio: must be within (0, 1], got 0"),
    (["--resume", "--overwrite"], "not allowed with argument"),
])
def test_bad_settings_stop_at_the_command_line_in_one_line(data, tmp_path, flags, expected):
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "cotrain.py", "--mobile", data["mobile"], "--preset", "tiny",
                             "--out", str(out), *flags], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and expected in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()  # no run folder left behind


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_cuda_device_without_cuda_is_one_line(data, tmp_path):
    result = subprocess.run([sys.executable, "cotrain.py", "--mobile", data["mobile"], "--preset", "tiny",
                             "--device", "cuda", "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("cotrain.py: error: --device cuda: this torch")


def test_an_unreadable_checkpoint_is_said_in_whole_sentences(tmp_path):
    """torch.load's errors for a damaged file run to a page of advice on unpickling; the message cut that at 200
    characters, mid-sentence. It names the file, the failure's first sentence and what was expected."""
    whole = tmp_path / "whole.ckpt"
    torch.save({"kind": "act", "weights": torch.zeros(1000)}, whole)
    files = {"random.ckpt": bytes(range(256)) * 4, "text.ckpt": b"hello\n", "cut.ckpt": whole.read_bytes()[:600]}
    for name, content in files.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CheckpointError) as e:
            cotrain.read_checkpoint(tmp_path / name)
        message = str(e.value)
        assert message.startswith(f"{tmp_path / name}: not a readable checkpoint (torch.load: "), message
        assert message.endswith("); expected a whole file that cotrain.py wrote") and len(message) < 400, message
        assert "Re-running" not in message  # torch's advice to load with weights_only=False: not for a user


def test_every_config_field_is_a_flag():
    """A setting a user cannot reach from the command line is one the README cannot honestly document."""
    import chunk_error
    import evaluate
    import teleop

    for module, cls in ((cotrain, TrainConfig), (evaluate, evaluate.Config), (teleop, teleop.Config),
                        (chunk_error, chunk_error.Config)):
        dests = {a.dest for a in module.build_parser()._actions}
        missing = {f.name for f in dataclasses.fields(cls)} - dests
        assert not missing, f"{module.__name__}: no flag for {sorted(missing)}"


def test_config_json_records_the_values_that_ran(data, tmp_path):
    run = tmp_path / "run"
    train(tiny_cfg(data, run, steps=2, val_every=2))
    config = json.loads((run / "config.json").read_text())
    assert config["batch_size"] == 4 and config["lr"] == 3e-3 and config["lr_backbone"] == 1e-4  # tiny's
    assert config["image_size"] == [H, W] and config["cameras"] == ["cam_high", "cam_left_wrist", "cam_right_wrist"]
    assert config["precision"] in ("fp32", "bf16") and config["device"] == "cpu" and config["augment"] is False
    assert config["model"]["chunk_size"] == 10 and config["data"]["mobile"]["episodes"] == 4
    assert config["data"]["mobile"]["codecs"] == ["jpeg"] and config["data"]["static"]["steps"] == 120
    assert config["provenance"]["packages"]["torch"] == torch.__version__
    ckpt = torch.load(run / "policy_last.ckpt", weights_only=True)
    assert ckpt["train_config"]["lr"] == 3e-3 and ckpt["train_config"]["image_size"] == [H, W]


def test_ctrl_c_saves_a_checkpoint_that_resume_continues(data, tmp_path):
    """Ctrl-C as a terminal sends it: to the whole process group, data-loading workers included."""
    import signal
    import time

    run = tmp_path / "run"
    args = ["--mobile", data["mobile"], "--static", data["static"], "--preset", "tiny", "--steps", "100000",
            "--val-every", "100000", "--workers", "2", "--out", str(run)]
    child = subprocess.Popen([sys.executable, "cotrain.py", *args], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 300  # catches a hang, not a slow machine
        while not ((run / "log.jsonl").exists() and (run / "log.jsonl").read_text().count("\n") >= 3):
            assert child.poll() is None and time.monotonic() < deadline, child.stderr.read()
            time.sleep(0.1)
        os.killpg(child.pid, signal.SIGINT)
        _, err = child.communicate(timeout=300)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 130 and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("interrupted at step ") and last.endswith("--resume"), last
    step = int(last.split()[3])
    ckpt = torch.load(run / "policy_last.ckpt", weights_only=True)
    rows = (run / "log.jsonl").read_text().splitlines()
    assert ckpt["step"] == step == len(rows) >= 3  # the checkpoint is of the last step logged
    resume = last.split("continue with: ", 1)[1]
    assert "--resume" in resume and str(run) in resume
    cotrain.main([*args[:args.index("--steps") + 1], str(step + 2), *args[args.index("--steps") + 2:], "--resume"])
    assert torch.load(run / "policy_last.ckpt", weights_only=True)["step"] == step + 2
