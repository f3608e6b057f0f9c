"""Speed and memory benchmarks: training throughput and peak memory per preset, inference latency, data loading.

A benchmark, not a test: numbers depend on the machine, so compare ratios on one machine. Each measurement
runs in a fresh process so that its peak memory is its own.

    python bench.py                                  # everything, defaults sized for a 2-core CPU
    python bench.py --only train --presets tiny cpu --image-size 120 160 --steps 5
    python bench.py --only train --presets cpu --variants dec_layers=4 dec_layers=1   # config changes side by side
    python bench.py --only infer --device cuda       # latency per query at 120x160 and 480x640
    python bench.py --only train infer --policy vinn  # BYOL steps; queries searching an index of 31,500 steps
    python bench.py --only data --data data/mobile_handover --workers 0 2
    python bench.py --only teleop --teleop-steps 500   # the 50 Hz recording loop against an emulated robot
    python bench.py --only robot-loop --policy-latency 0.082 0.577   # evaluate.py --robot with a slow policy
    python bench.py --only sim           # a sim control step with three cameras, per task; each camera's render
    python bench.py --only lerobot       # LeRobotDataset export and import per 1000 frames, size on disk
    python bench.py --only reference     # the paper's shapes beside the reference code's figures (issue 10)
    python bench.py --only reference --precision fp32 --allocator default --layout contiguous   # one change off
"""

from __future__ import annotations

import argparse
import ast
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from cotrain import (
    POLICIES,
    PRECISIONS,
    EpisodeSet,
    Mixture,
    Pool,
    StepSampler,
    keep_freed_memory,
    norm_stats,
    pick_device,
    use_bf16,
)
from episodes import CAMERA_NAMES, EpisodeWriter


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def fake_batch(cfg, batch: int, size: tuple[int, int], device) -> dict:
    g = torch.Generator().manual_seed(0)
    return {"qpos": torch.randn(batch, cfg.state_dim, generator=g).to(device),
            "images": torch.rand(batch, cfg.n_cameras, 3, *size, generator=g).to(device),
            "action": torch.randn(batch, cfg.chunk_size, cfg.action_dim, generator=g).to(device),
            "is_pad": torch.zeros(batch, cfg.chunk_size, dtype=torch.bool).to(device)}


def sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def parse_variant(text: str) -> dict:
    """'dec_layers=1,shared_backbone=True' -> {'dec_layers': 1, 'shared_backbone': True}: config fields to change
    (the names are checked against the policy's config when it is built); '' is the preset itself."""
    overrides = {}
    for item in filter(None, text.split(",")):
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ValueError(f"--variants: expected FIELD=VALUE[,FIELD=VALUE...], got {item!r} in {text!r}")
        try:
            overrides[name.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            overrides[name.strip()] = value.strip()  # a plain word, e.g. backbone_norm=group_norm
    return overrides


def build(policy: str, preset: str, **overrides):
    model_cls, _, make_config = POLICIES[policy]
    cfg = make_config(preset, **overrides)
    return cfg, model_cls(cfg)


def bench_train(preset: str, size, steps: int, device, bf16: bool, batch: int | None,
                channels_last: bool = False, policy: str = "act", variant: str = "") -> dict:
    """Median time of a full optimizer step (forward, loss, backward, AdamW) after a warm-up step."""
    cfg, model = build(policy, preset, **{**parse_variant(variant), **({"batch_size": batch} if batch else {})})
    model = model.to(device).train()
    if channels_last:
        model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.param_groups(), fused=device.type in ("cpu", "cuda"))  # as cotrain.py
    data = fake_batch(cfg, cfg.batch_size, size, device)
    times = []
    for i in range(steps + 1):
        sync(device)
        t0 = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = model.loss(data)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if hasattr(model, "after_step"):
            model.after_step()
        sync(device)
        if i:  # the first step allocates and warms up
            times.append(time.perf_counter() - t0)
    s = statistics.median(times)
    peak = torch.cuda.max_memory_allocated() / 2**20 if device.type == "cuda" else peak_rss_mb()
    return {"what": "train", "policy": policy, "preset": preset, "variant": variant, "image_size": list(size),
            "batch": cfg.batch_size,
            "bf16": bf16, "channels_last": channels_last, "s_per_step": s, "samples_per_s": cfg.batch_size / s,
            "peak_mb": peak, "params_m": sum(p.numel() for p in model.parameters() if p.requires_grad) / 1e6}


@torch.inference_mode()
def bench_infer(preset: str, size, reps: int, device, bf16: bool, channels_last: bool = False,
                policy: str = "act", variant: str = "", index_size: int = 31_500, vinn_k: int = 10) -> dict:
    """Latency of one query at batch 1 (the robot's case; Diffusion: its DDIM steps; VINN: the encoders and
    the search of an index of index_size random steps for the vinn_k nearest), median over reps."""
    cfg, model = build(policy, preset, **parse_variant(variant))
    model = model.to(device).eval()
    if channels_last:
        model.to(memory_format=torch.channels_last)
    data = fake_batch(cfg, 1, size, device)
    if hasattr(model, "set_index"):  # VINN: a query searches an index of every training step
        g = torch.Generator().manual_seed(1)
        dim = model.features(data["images"]).shape[1]
        model.set_index(torch.randn(index_size, dim, generator=g).to(device),
                        torch.randn(index_size, cfg.state_dim, generator=g).to(device),
                        torch.randn(index_size, cfg.action_dim, generator=g).to(device), [index_size])
        model.cfg.k = vinn_k
    if bf16:  # weights cast once, as cotrain.LoadedPolicy does: autocast would cast them again every query
        getattr(model, "cast_for_inference", model.to)(torch.bfloat16)
        data = {k: v.to(torch.bfloat16) if v.is_floating_point() else v for k, v in data.items()}
    times = []
    for i in range(reps + 3):
        sync(device)
        t0 = time.perf_counter()
        model.predict(data["images"], data["qpos"])
        sync(device)
        if i >= 3:
            times.append(time.perf_counter() - t0)
    return {"what": "infer", "policy": policy, "preset": preset, "variant": variant, "image_size": list(size),
            "bf16": bf16,
            "channels_last": channels_last,
            "ms_per_query": 1000 * statistics.median(times), "p95_ms": 1000 * float(np.percentile(times, 95)),
            **({"index_size": model.cfg.index_size, "k": model.cfg.k} if hasattr(model, "set_index") else {})}


def synthetic_episodes(folder: Path, n: int = 4, T: int = 200, size=(120, 160), base: bool = True) -> Path:
    """Episodes with textured frames, so JPEG decoding costs what it costs on rendered images."""
    rng = np.random.default_rng(0)
    tile = np.gcd(np.gcd(*size), 8)
    pattern = rng.integers(0, 255, (size[0] // tile, size[1] // tile, 3), dtype=np.uint8)
    for _ in range(n):
        with EpisodeWriter(folder, CAMERA_NAMES) as w:
            for t in range(T):
                img = np.kron(np.roll(pattern, t, axis=1), np.ones((tile, tile, 1), np.uint8))
                obs = {"qpos": rng.normal(size=14).astype(np.float32), "qvel": np.zeros(14, np.float32),
                       "effort": np.zeros(14, np.float32), "images": {c: img for c in CAMERA_NAMES}}
                w.add(obs, rng.normal(size=16) if base else np.r_[rng.normal(size=14), 0.0, 0.0])
    return folder


def bench_data(folder: str | None, workers: int, batches: int, batch: int, size) -> dict:
    """Samples per second of the co-training data pipeline alone (decode, resize, normalize, collate): half the
    samples from the mobile episodes, half from static ones (synthetic at `size` unless a folder is given)."""
    with tempfile.TemporaryDirectory() as tmp:
        size = tuple(size or (120, 160))
        mobile = EpisodeSet([folder or synthetic_episodes(Path(tmp) / "mobile", size=size)])
        static = None if folder else EpisodeSet([synthetic_episodes(Path(tmp) / "static", size=size, base=False)])
        ds = Mixture(Pool(mobile, np.arange(len(mobile))), static and Pool(static, np.arange(len(static))),
                     norm_stats(mobile), 45, size, seed=0, static_prob=0.5 if static else 0.0)
        loader = torch.utils.data.DataLoader(ds, batch_size=batch, sampler=StepSampler(0, batches + 2, batch),
                                             num_workers=workers, prefetch_factor=4 if workers else None)
        it = iter(loader)
        next(it), next(it)  # workers started and warm
        t0 = time.perf_counter()
        for _ in range(batches):
            next(it)
        s = time.perf_counter() - t0
    return {"what": "data", "workers": workers, "batch": batch, "image_size": list(size),
            "samples_per_s": batches * batch / s}


def bench_sim(task: str, size, steps: int) -> dict:
    """Milliseconds per control step of the sim with every camera rendered each step (as when recording a
    demonstration), against the same steps without cameras, and each camera's render alone. The actions are
    the scripted expert's, computed once beforehand, so neither figure includes the expert."""
    from sim_env import SimEnv

    def run(env, actions) -> float:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        return 1e3 * (time.perf_counter() - t0) / len(actions)

    bare = SimEnv(task, image_size=size, cameras=())
    bare.reset(seed=0)
    actions = []
    for _ in range(min(steps, bare.episode_len)):
        actions.append(bare.expert())
        bare.step(actions[-1])
    physics_ms = min(run(bare, actions) for _ in range(2))
    bare.close()
    env = SimEnv(task, image_size=size)
    step_ms = min(run(env, actions) for _ in range(2))
    render_ms = {}
    for cam in env.camera_names:  # in the state the episode ended in
        t0 = time.perf_counter()
        for _ in range(20):
            env.render(cam)
        render_ms[cam] = 1e3 * (time.perf_counter() - t0) / 20
    env.close()
    return {"what": "sim", "task": task, "image_size": list(size), "steps": len(actions), "step_ms": step_ms,
            "physics_ms": physics_ms, "render_ms": render_ms}


def bench_lerobot(folder: str | None, size, codec: str) -> dict:
    """Seconds per 1000 frames of LeRobotDataset export and import, and the bytes on disk beside the HDF5
    source (synthetic: 2 episodes of 500 steps, 3 cameras at `size`, textured frames that compress badly)."""
    from lerobot_format import export_lerobot, import_lerobot

    def size_of(path: Path) -> int:
        return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(folder) if folder else synthetic_episodes(Path(tmp) / "src", n=2, T=500, size=tuple(size))
        t0 = time.perf_counter()
        done = export_lerobot(src, Path(tmp) / "ds", codec=codec, task="bench")
        t1 = time.perf_counter()
        import_lerobot(Path(tmp) / "ds", Path(tmp) / "back")
        t2 = time.perf_counter()
        per = 1000 / done["frames"]
        return {"what": "lerobot", "codec": codec, "frames": done["frames"], "cameras": len(done["cameras"]),
                "image_size": list(size) if not folder else None, "data": folder,
                "export_s_per_1000": (t1 - t0) * per, "import_s_per_1000": (t2 - t1) * per,
                "hdf5_mb": size_of(src) / 2 ** 20, "lerobot_mb": size_of(Path(tmp) / "ds") / 2 ** 20,
                "reimported_mb": size_of(Path(tmp) / "back") / 2 ** 20}


def bench_teleop(size: tuple[int, int], steps: int, episodes: int, latency: float) -> dict:
    """teleop.py's real-robot session against the emulated Mobile ALOHA of the tests (four pty servo chains, a
    Tracer on a virtual CAN bus, three video files as cameras at `size`), recording JPEG episodes at 50 Hz.
    With `latency` > 0 each servo reply is delayed as on a real bus: the USB latency timer plus wire time."""
    import teleop
    from robot import MobileAloha
    from tests.emulators import EmulatedRig

    start = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.1] * 2)
    with tempfile.TemporaryDirectory() as tmp, \
            EmulatedRig(tmp, size, video_seconds=episodes * (steps * 0.02 + 2) + 5, textured=True,
                        latency=latency, baudrate=1e6 if latency else None) as rig:
        rig.operate(lambda t: start + 0.2 * np.sin(2 * np.pi * 0.5 * t), lambda t: (0.2, 0.1))
        cfg = teleop.Config(task="bench", episodes=episodes, out=f"{tmp}/out", episode_len=steps, min_hz=0)
        with MobileAloha(rig.config) as aloha:
            session = teleop.record_session(
                aloha, lambda obs: np.concatenate([aloha.leader_action(), obs["base_vel"]]), cfg, steps,
                {"task": "bench"}, sim=False, realtime=True, after_episode=aloha.closing_ceremony)
            cams = {name: (c.frames, c.stale, c.dropped) for name, c in aloha.cameras.items()}
        a = session.attempts
        return {"what": "teleop", "image_size": list(size), "steps": steps, "episodes": len(a), "latency": latency,
                "hz": [s.hz for s in a], "mean_period_ms": [1e3 * s.seconds / s.steps for s in a],
                "p99_period_ms": [1e3 * s.p99_period for s in a], "jitter_ms": [1e3 * s.jitter for s in a],
                "busy_ms": [1e3 * s.busy for s in a], "overruns": [s.overruns for s in a], "cameras": cams,
                "mb_per_episode": sum(p.stat().st_size for p in session.files) / 1e6 / len(a)}


class SlowPolicy:
    """A stand-in for a trained policy that costs `latency` seconds a query (sleeping, so it measures the loop,
    not this machine's compute): arms at the start pose, the base driven at 0.1 m/s."""
    kind, task, camera_names, image_size, chunk_size, step, data_seeds = "slow", None, (), (48, 64), 45, 0, set()

    def __init__(self, latency: float):
        self.latency = latency

    def act(self, images, qpos) -> np.ndarray:
        from robot import START_ARM_POSE
        time.sleep(self.latency)
        return np.tile([*START_ARM_POSE, 0.5, *START_ARM_POSE, 0.5, 0.1, 0.0], (self.chunk_size, 1))


def bench_robot_loop(latency: float, steps: int, background: bool) -> dict:
    """evaluate.py's robot rollout against the emulated Mobile ALOHA with a policy that costs `latency` s a query,
    its queries in the loop or off it: the loop's period, steps over 20 ms, steps no chunk covered, and how
    often the loop left the base without a command for longer than its 100 ms watchdog allows."""
    import evaluate
    from robot import MobileAloha
    from tests.emulators import EmulatedRig

    policy = SlowPolicy(latency)
    with tempfile.TemporaryDirectory() as tmp, EmulatedRig(tmp, (48, 64), video_seconds=steps * 0.02 + 30) as rig:
        cfg = evaluate.Config(robot=True, task="bench", base_delay=13)
        executor = evaluate.make_executor(policy, cfg)
        timing = evaluate.Timing()
        with MobileAloha(rig.config, leaders=False, drive_base=True) as aloha:
            sent, command = [], aloha.base.command

            def timed_command(v: float, w: float) -> None:  # when the loop itself commands the base
                sent.append(time.perf_counter())
                command(v, w)

            aloha.base.command = timed_command
            lead = evaluate.query_lead([latency])
            bg = evaluate.BackgroundQueries(policy, executor, timing, lead) if background else None
            try:
                observations = evaluate.robot_trial(aloha, policy, executor, steps, timing, lambda: (0, 1), bg)
                evaluate.run_trial(observations)
            finally:
                if bg is not None:
                    bg.close()
    gaps = np.diff(sent) if len(sent) > 1 else np.zeros(1)  # the watchdog stops the base after 100 ms without one
    loop = timing.summary()["loop"]
    return {"what": "robot-loop", "latency": latency, "background": background, "steps": steps,
            "lead": bg.lead if bg else None, "queries": len(timing.queries),
            "watchdog_gaps": int(np.sum(gaps > 0.1)), "max_gap_ms": 1e3 * float(gaps.max()), **loop}


# The reference implementation (act-plus-plus) measured on this machine beside the project before the speed work:
# the paper's ACT (hidden 512, ff 3200, 4/7 layers, one ResNet18 per camera, 3 cameras, chunk 45, fp32, 2
# threads), the median of 3 alternating rounds; data loader rows are the middle of the range measured.
# (figure, kind, image size, batch, reference value, unit, goal: how many times better the project should be)
REFERENCE = [
    ("train step, 240x320, batch 8", "train", (240, 320), 8, 4.21, "s/step", 3),
    ("train step, 480x640, batch 2", "train", (480, 640), 2, 4.81, "s/step", 3),
    ("inference, batch 1, 480x640", "infer", (480, 640), 1, 671.0, "ms", 3),
    ("inference, batch 1, 240x320", "infer", (240, 320), 1, 189.0, "ms", 3),
    ("data loader, co-training, 2 workers, 120x160, batch 8", "data", (120, 160), 8, 540.0, "samples/s", 2),
    ("data loader, co-training, 2 workers, 480x640, batch 8", "data", (480, 640), 8, 107.0, "samples/s", 2),
]


def run_one(args) -> dict:
    device = pick_device(args.device)
    torch.set_num_threads(args.threads)
    if args.allocator == "keep":  # as cotrain.py does at the start of training
        keep_freed_memory()
    bf16 = use_bf16(args.precision, device)
    channels_last = args.layout == "channels_last" or (args.layout == "auto" and args.one == "infer")
    if args.one == "train":
        return bench_train(args.presets[0], tuple(args.image_size), args.steps, device, bf16, args.batch_size,
                           channels_last, args.policy, args.variants[0])
    if args.one == "infer":
        return bench_infer(args.presets[0], tuple(args.image_size), args.reps, device, bf16, channels_last,
                           args.policy, args.variants[0], args.index_size)
    if args.one == "teleop":
        return bench_teleop(tuple(args.image_size), args.teleop_steps, args.teleop_episodes, args.bus_latency[0])
    if args.one == "robot-loop":
        return bench_robot_loop(args.policy_latency[0], args.loop_steps, args.background)
    if args.one == "lerobot":
        return bench_lerobot(args.data, args.image_size, args.codec)
    if args.one == "sim":
        return bench_sim(args.task, tuple(args.image_size), args.sim_steps)
    return bench_data(args.data, args.workers[0], args.batches, args.batch_size or 8,
                      tuple(args.image_size) if args.image_size else None)


def reference_jobs(args) -> list[list[str]]:
    jobs = []
    for _, kind, (h, w), batch, *_ in REFERENCE:
        job = ["--one", kind, "--image-size", str(h), str(w)]
        if kind == "train":
            job += ["--presets", "paper", "--batch-size", str(batch), "--steps", str(args.steps)]
        elif kind == "infer":
            job += ["--presets", "paper", "--reps", str(args.reps)]
        else:
            job += ["--workers", "2", "--batches", str(args.batches), "--batch-size", str(batch)]
        jobs.append(job)
    return jobs


def reference_table(results: list[dict | None]) -> str:
    """The project beside the reference figures: ratio > 1 is the project faster."""
    lines = ["| figure | reference | project | ratio | goal |", "|---|---|---|---|---|"]
    for (figure, kind, _, _, ref, unit, goal), r in zip(REFERENCE, results, strict=True):
        if r is None:
            lines.append(f"| {figure} | {ref:g} {unit} | failed | | {goal}x |")
            continue
        value = {"train": r.get("s_per_step"), "infer": r.get("ms_per_query"), "data": r.get("samples_per_s")}[kind]
        ratio = value / ref if kind == "data" else ref / value
        shown = f"{value:.2f} {unit}" if kind == "train" else f"{value:.0f} {unit}"
        lines.append(f"| {figure} | {ref:g} {unit} | {shown} | {ratio:.2f}x | {goal}x |")
    return "\n".join(lines)


KINDS = ["train", "infer", "data", "teleop", "robot-loop", "lerobot", "sim"]
MODES = [*KINDS, "reference"]


def flags(r: dict) -> str:
    return ("bf16 " if r["bf16"] else "fp32 ") + ("channels_last " if r["channels_last"] else "")


def child(job: list[str], common: list[str]) -> dict | None:
    """One measurement in a fresh process, so that its peak memory and allocator state are its own."""
    res = subprocess.run([sys.executable, __file__, *job, *common], capture_output=True, text=True)
    if res.returncode:
        print(f"failed: {' '.join(job)}\n{res.stderr[-1500:]}", file=sys.stderr)
        return None
    return json.loads(res.stdout.strip().splitlines()[-1])


def build_parser() -> argparse.ArgumentParser:
    """The command line; no config dataclass here, so each flag's help is written out."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", choices=MODES, nargs="*", default=KINDS,
                   help="what to measure (reference: the paper's shapes beside the reference code's figures; "
                        "default: all but reference)")
    p.add_argument("--policy", default="act", choices=list(POLICIES),
                   help="train and infer: the policy kind (VINN trains its BYOL encoders; default: %(default)s)")
    p.add_argument("--index-size", type=int, default=31_500,
                   help="infer, VINN: steps in the retrieval index a query searches (default: %(default)s, "
                        "open_drawer's 45 training episodes of 700 steps)")
    p.add_argument("--presets", nargs="+", default=["tiny", "cpu", "paper"],
                   help="train and infer: the model presets to measure (default: %(default)s)")
    p.add_argument("--variants", nargs="+", default=[""], metavar="FIELD=VALUE[,...]",
                   help="train and infer: config changes to measure, each a variant of every preset, side by side "
                        "(e.g. dec_layers=4 dec_layers=1; n_cameras=1,shared_backbone=True; default: the presets)")
    p.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"),
                   help="train and data image size (default 120 160); inference always runs 120x160 and 480x640")
    p.add_argument("--steps", type=int, default=3, help="timed training steps per preset (default: %(default)s)")
    p.add_argument("--reps", type=int, default=10, help="timed inference queries per setting (default: %(default)s)")
    p.add_argument("--batch-size", type=int, default=None, help="training batch (default: the preset's)")
    p.add_argument("--data", default=None, help="an episode folder for the data benchmark (default: synthetic)")
    p.add_argument("--workers", type=int, nargs="+", default=[0, 2],
                   help="data: the data-loader worker counts to measure (default: %(default)s)")
    p.add_argument("--batches", type=int, default=20, help="data: batches loaded per measurement (default: "
                                                           "%(default)s)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or mps, as cotrain.py (default: %(default)s)")
    p.add_argument("--threads", type=int, default=torch.get_num_threads(),
                   help="torch threads in each measurement (default: torch's own, %(default)s here)")
    p.add_argument("--teleop-steps", type=int, default=500, help="steps per teleop episode (default: %(default)s)")
    p.add_argument("--teleop-episodes", type=int, default=3,
                   help="teleop: episodes recorded per measurement (default: %(default)s)")
    p.add_argument("--bus-latency", type=float, nargs="+", default=[0.0, 0.001], metavar="S",
                   help="teleop: emulated USB latency per servo reply (plus 1 Mbps wire time when > 0)")
    p.add_argument("--precision", default="auto", choices=PRECISIONS,
                   help="train and infer: bf16 autocast or fp32; auto as cotrain.py (default: %(default)s)")
    p.add_argument("--bf16", dest="precision", action="store_const", const="bf16", help="--precision bf16")
    p.add_argument("--layout", default="auto", choices=["auto", "channels_last", "contiguous"],
                   help="the backbones' memory format; auto: as the project runs them, contiguous to train "
                        "(cotrain.py) and channels_last to infer (cotrain.LoadedPolicy) (default: %(default)s)")
    p.add_argument("--allocator", default="keep", choices=["keep", "default"],
                   help="keep: glibc keeps freed memory, as cotrain.py sets it; default: glibc's own "
                        "(default: %(default)s)")
    p.add_argument("--codec", default="h264", choices=["h264", "av1"],
                   help="lerobot: the exported videos' codec (default: %(default)s)")
    p.add_argument("--tasks", nargs="+", default=["transfer_cube", "open_drawer"],
                   help="sim: the tasks whose control step is timed (default: %(default)s)")
    p.add_argument("--sim-steps", type=int, default=300, help="sim: control steps timed per task (default: "
                                                              "%(default)s)")
    p.add_argument("--task", help=argparse.SUPPRESS)  # a child process
    p.add_argument("--json", action="store_true", help="print one JSON object per measurement")
    p.add_argument("--policy-latency", type=float, nargs="+", default=[0.082, 0.577], metavar="S",
                   help="robot-loop: seconds a policy query takes (default: the cpu preset at 120x160 and 480x640)")
    p.add_argument("--loop-steps", type=int, default=500, help="robot-loop: control steps per measurement")
    p.add_argument("--background", action="store_true", help=argparse.SUPPRESS)  # a child process: off the loop
    p.add_argument("--one", choices=KINDS, help=argparse.SUPPRESS)  # a child process
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args)))
        return 0

    jobs = []
    size = args.image_size or [120, 160]
    common = ["--device", args.device, "--threads", str(args.threads), "--precision", args.precision, "--policy",
              args.policy,
              "--layout", args.layout, "--allocator", args.allocator, "--index-size", str(args.index_size)]
    for variant in args.variants:
        parse_variant(variant)  # a malformed one fails here, before any measurement runs
    if "train" in args.only:
        for preset in args.presets:
            for variant in args.variants:
                jobs.append(["--one", "train", "--presets", preset, "--variants", variant, "--image-size",
                             *map(str, size), "--steps", str(args.steps)]
                            + (["--batch-size", str(args.batch_size)] if args.batch_size else []))
    if "infer" in args.only:
        for preset in args.presets:
            for variant in args.variants:
                for hw in ((120, 160), (480, 640)):
                    jobs.append(["--one", "infer", "--presets", preset, "--variants", variant, "--image-size",
                                 *map(str, hw), "--reps", str(args.reps)])
    if "data" in args.only:
        for w in args.workers:
            jobs.append(["--one", "data", "--workers", str(w), "--batches", str(args.batches)]
                        + (["--data", args.data] if args.data else []) + ["--image-size", *map(str, size)])
    if "teleop" in args.only:
        for hw, latency in ((hw, lat) for hw in ((48, 64), (480, 640)) for lat in args.bus_latency):
            jobs.append(["--one", "teleop", "--image-size", *map(str, hw), "--teleop-steps", str(args.teleop_steps),
                         "--teleop-episodes", str(args.teleop_episodes), "--bus-latency", str(latency)])
    if "robot-loop" in args.only:
        for latency in args.policy_latency:
            for background in (False, True):
                jobs.append(["--one", "robot-loop", "--policy-latency", str(latency), "--loop-steps",
                             str(args.loop_steps)] + (["--background"] if background else []))
    if "lerobot" in args.only:
        for hw in ((120, 160), (480, 640)) if not args.data else ((0, 0),):
            jobs.append(["--one", "lerobot", "--image-size", *map(str, hw), "--codec", args.codec]
                        + (["--data", args.data] if args.data else []))
    if "sim" in args.only:
        for task in args.tasks:
            jobs.append(["--one", "sim", "--task", task, "--image-size", *map(str, size), "--sim-steps",
                         str(args.sim_steps)])
    if "reference" in args.only:
        results = [child(job, [*common, "--policy", "act"]) for job in reference_jobs(args)]  # the reference is ACT
        for r in results:
            if r is not None and args.json:
                print(json.dumps(r))
        print(f"precision {args.precision}, layout {args.layout}, allocator {args.allocator}, "
              f"{args.threads} threads, {args.device}")
        print(reference_table(results))
    for job in jobs:
        r = child(job, common)
        if r is None:
            continue
        if args.json:
            print(json.dumps(r))
        elif r["what"] == "train":
            print(f"train  {r['policy']} {r['preset']:<6} {r['variant'] + ' ' if r['variant'] else ''}"
                  f"{r['image_size'][0]}x{r['image_size'][1]} "
                  f"batch {r['batch']:<3} "
                  f"{flags(r)}{r['s_per_step']:.3f} s/step  {r['samples_per_s']:.1f} samples/s  "
                  f"peak {r['peak_mb']:.0f} MB  ({r['params_m']:.1f} M params)")
        elif r["what"] == "infer":
            print(f"infer  {r['policy']} {r['preset']:<6} {r['variant'] + ' ' if r['variant'] else ''}"
                  f"{r['image_size'][0]}x{r['image_size'][1]} batch 1  "
                  f"{flags(r)}{r['ms_per_query']:.1f} ms/query (p95 {r['p95_ms']:.1f})"
                  + (f", index of {r['index_size']} steps, k {r['k']}" if "index_size" in r else ""))
        elif r["what"] == "teleop":
            frames = ", ".join(f"{n} {f} frames {s} stale {d} dropped" for n, (f, s, d) in r["cameras"].items())
            print(f"teleop {r['image_size'][0]}x{r['image_size'][1]} cameras, bus latency {1e3 * r['latency']:g} ms, "
                  f"{r['episodes']} x {r['steps']} steps: "
                  f"{np.mean(r['hz']):.2f} Hz, mean period {np.mean(r['mean_period_ms']):.2f} ms, "
                  f"p99 period {max(r['p99_period_ms']):.2f} ms, jitter (std) {np.mean(r['jitter_ms']):.2f} ms, "
                  f"work {np.mean(r['busy_ms']):.2f} ms/step, overruns {sum(r['overruns'])}, "
                  f"{r['mb_per_episode']:.1f} MB/episode; {frames}")
        elif r["what"] == "robot-loop":
            how = f"off the loop (lead {r['lead']})" if r["background"] else "in the loop"
            print(f"robot loop, a {1e3 * r['latency']:.0f} ms policy, queries {how}, {r['steps']} steps: period p50 "
                  f"{r['period_p50_ms']:.1f} ms, p99 {r['period_p99_ms']:.1f} ms, {r['overruns']} steps over 20 ms, "
                  f"{r['stalls']} with no chunk (held); base commands at most {r['max_gap_ms']:.0f} ms apart, "
                  f"{r['watchdog_gaps']} gaps over the 100 ms watchdog")
        elif r["what"] == "lerobot":
            what = r["data"] or f"synthetic {r['image_size'][0]}x{r['image_size'][1]}"
            print(f"lerobot {what}, {r['cameras']} cameras, {r['frames']} frames, {r['codec']}: export "
                  f"{r['export_s_per_1000']:.1f} s / 1000 frames, import {r['import_s_per_1000']:.1f} s; on disk "
                  f"HDF5 {r['hdf5_mb']:.1f} MB, LeRobot {r['lerobot_mb']:.1f} MB, "
                  f"re-imported {r['reimported_mb']:.1f} MB")
        elif r["what"] == "sim":
            cams = ", ".join(f"{c} {ms:.1f}" for c, ms in r["render_ms"].items())
            print(f"sim    {r['task']} {r['image_size'][0]}x{r['image_size'][1]}, {r['steps']} expert steps: "
                  f"{r['step_ms']:.1f} ms/step with every camera rendered, {r['physics_ms']:.1f} without; "
                  f"one render (ms): {cams}")
        else:
            print(f"data   workers {r['workers']}  batch {r['batch']}  {r['samples_per_s']:.0f} samples/s")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
