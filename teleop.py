"""Whole-body teleoperation and recording at 50 Hz: a policy drives a robot, and every step goes to disk.

A policy gives each step's 16-D action (the scripted expert in sim, the leader arms and the backdriven base
on the real robot), the robot executes it, and the (observation, action) pairs stream into
`episode_N.hdf5` files (episodes.py). One loop, `record_episode`, serves both: on the robot it paces
itself to DT; in sim it runs as fast as physics and cameras allow. Either way it measures its own timing.

    python teleop.py --sim --task transfer_cube --episodes 50          # writes data/transfer_cube/
    python teleop.py --sim --task insertion --episodes 10 --out data/ins --image-size 240 320 --raw

In sim, attempt i uses scene seed --seed + i. An expert episode that fails is dropped (unless
--keep-failed) and the next seed is tried, until --episodes successes are written or --max-tries attempts
are used. Ctrl-C drops the episode being recorded and keeps the finished ones (exit status 130).
The real-robot mode (`--task T --episodes N --out DIR`, without --sim) needs robot.py and comes with it.
"""

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from episodes import EpisodeWriter
from sim_env import SimEnv


@dataclass
class Config:
    sim: bool = False                         # drive the PyBullet sim with its scripted expert (required for now)
    task: str = "transfer_cube"               # task to record (sim: a key of sim_env.TASKS)
    episodes: int = 50                        # successful episodes to write
    out: str | None = None                    # output folder; None means data/<task>
    seed: int = 0                             # sim: attempt i uses scene seed seed + i
    image_size: tuple[int, int] = (120, 160)  # sim camera resolution (H, W); rendering dominates the cost
    raw: bool = False                         # store raw frames instead of JPEG (quality 50, as ALOHA does)
    keep_failed: bool = False                 # also write episodes whose expert failed (attr success=False)
    max_tries: int | None = None              # sim: attempts before giving up; None means 2 * episodes + 5
    episode_len: int | None = None            # steps per episode; None means the task's own episode_len

    @property
    def out_dir(self) -> Path:
        return Path(self.out or f"data/{self.task}")

    @property
    def tries(self) -> int:
        return self.max_tries or 2 * self.episodes + 5


# -----------------------------------------------------------------------------
# the recording loop, shared by sim and the real robot


@dataclass
class EpisodeStats:
    """What one episode did and how steadily its loop ran (steps over DT are late on a real robot)."""
    steps: int               # (obs, action) pairs written
    seconds: float           # wall time of the steps (reset excluded)
    hz: float                # mean loop rate, steps / seconds
    p99_period: float        # 99th percentile of the step period, s
    jitter: float            # standard deviation of the step period, s
    overruns: int            # steps whose work (policy + write + robot step) took longer than the robot's dt
    success: bool | None     # the robot's own verdict at the end (sim); None where it cannot tell (real robot)
    stage: int | None        # sub-tasks done at the end (sim); None on the real robot


def record_episode(robot, policy: Callable[[], np.ndarray], writer: EpisodeWriter, steps: int, *,
                   seed: int | None = None, realtime: bool = False) -> EpisodeStats:
    """Reset the robot, then `steps` times: action = policy(), writer.add(obs, action), obs = robot.step(action).

    So row t pairs the observation taken before action t, and the observation after the last action is not
    stored. `robot` is anything with the robot interface (reset/step/dt); `policy` returns the 16-D action
    for the current step; steps must be at least 1. With `realtime` each step starts robot.dt after the
    previous one, and a late step restarts the schedule instead of rushing the next ones. The writer is left
    open: keeping or dropping the episode is the caller's decision.
    """
    dt = robot.dt
    obs = robot.reset(seed=seed)
    starts, work = [], []
    deadline = time.perf_counter()
    for _ in range(steps):
        start = time.perf_counter()
        starts.append(start)
        action = policy()
        writer.add(obs, action)
        obs = robot.step(action)
        now = time.perf_counter()
        work.append(now - start)
        if realtime:
            deadline = max(deadline + dt, now)
            time.sleep(deadline - now)
    end = time.perf_counter()
    periods = np.diff(np.array(starts + [end]))
    return EpisodeStats(
        steps=steps, seconds=end - starts[0], hz=steps / (end - starts[0]),
        p99_period=float(np.percentile(periods, 99)), jitter=float(periods.std()),
        overruns=int(np.sum(np.array(work) > dt)),
        success=None if "success" not in obs else bool(obs["success"]),
        stage=None if "stage" not in obs else int(obs["stage"]))


# -----------------------------------------------------------------------------
# a recording session: episodes until enough are kept


@dataclass
class Session:
    """The outcome of a session, for the summary."""
    attempts: list[EpisodeStats] = field(default_factory=list)  # every recorded episode, kept or not
    files: list[Path] = field(default_factory=list)             # the episode files written

    @property
    def successes(self) -> int:
        return sum(s.success is not False for s in self.attempts)

    def summary(self, task: str, out: Path, dt: float) -> str:
        n, steps = len(self.attempts), sum(s.steps for s in self.attempts)
        seconds = sum(s.seconds for s in self.attempts)
        size = sum(path.stat().st_size for path in self.files)
        lines = [f"{task}: {self.successes}/{n} attempts succeeded ({n - self.successes} failed)"]
        if steps:
            p99 = max(s.p99_period for s in self.attempts)
            overruns = sum(s.overruns for s in self.attempts)
            lines.append(f"mean episode length {steps / n:.0f} steps; {1e3 * seconds / steps:.2f} ms per step "
                         f"({steps / seconds:.0f} Hz, worst p99 period {1e3 * p99:.2f} ms, "
                         f"{overruns} steps over {1e3 * dt:.0f} ms)")
        lines.append(f"wrote {len(self.files)} files, {size / 1e6:.2f} MB ({size} bytes), to {out}")
        return "\n".join(lines)


def record_session(robot, policy: Callable[[], np.ndarray], cfg: Config, steps: int, attrs: dict, *,
                   sim: bool, realtime: bool) -> Session:
    """Record episodes into cfg.out_dir until cfg.episodes have succeeded or cfg.tries attempts are used.

    An episode the robot reports as failed is dropped unless cfg.keep_failed; one whose success is unknown
    (the real robot) counts as a success. Whatever interrupts an episode (Ctrl-C, a robot fault) leaves
    nothing of it on disk and propagates; the finished episodes stay.
    """
    session = Session()
    bar = tqdm(total=cfg.episodes, desc=cfg.task, unit="episode")
    try:
        for attempt in range(cfg.tries):
            if session.successes >= cfg.episodes:
                break
            seed = cfg.seed + attempt
            writer = EpisodeWriter(cfg.out_dir, robot.camera_names, compress=not cfg.raw, sim=sim,
                                   attrs={**attrs, "seed": seed} if sim else attrs)
            try:
                stats = record_episode(robot, policy, writer, steps, seed=seed, realtime=realtime)
                session.attempts.append(stats)
                writer.attrs.update({k: v for k, v in (("success", stats.success), ("stage", stats.stage))
                                     if v is not None})
                if stats.success is not False or cfg.keep_failed:
                    session.files.append(writer.close())
            finally:
                writer.discard()  # no effect after close(); otherwise nothing of this attempt stays on disk
            bar.set_postfix({"ok": session.successes, "failed": len(session.attempts) - session.successes},
                            refresh=False)
            bar.update(int(stats.success is not False))
    finally:
        bar.close()
    return session


def record_sim(cfg: Config) -> int:
    """Record the scripted expert in sim; exit status 0 once cfg.episodes successful episodes are written."""
    try:
        env = SimEnv(cfg.task, image_size=tuple(cfg.image_size))
    except ValueError as e:  # an unknown task: SimEnv's message names it and lists the valid ones
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        try:
            cfg.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            print(f"error: cannot create output folder {cfg.out_dir}: {e.strerror or e}", file=sys.stderr)
            return 1
        attrs = {"task": cfg.task, "layout": env.layout}
        session = record_session(env, env.expert, cfg, cfg.episode_len or env.episode_len, attrs,
                                 sim=True, realtime=False)
        print(session.summary(cfg.task, cfg.out_dir, env.dt))
        if session.successes < cfg.episodes:
            print(f"error: only {session.successes} of {cfg.episodes} episodes succeeded in "
                  f"{len(session.attempts)} attempts (--max-tries {cfg.tries})", file=sys.stderr)
            return 1
        return 0
    finally:
        env.close()


# -----------------------------------------------------------------------------
# command line


def parse_args(argv: Sequence[str] | None = None) -> Config:
    d = Config()
    p = argparse.ArgumentParser(description="Record ALOHA episodes: the scripted expert in sim (--sim), "
                                            "or the leader arms on the real robot (needs robot.py).")
    p.add_argument("--sim", action="store_true", help="record in the PyBullet sim with the scripted expert")
    p.add_argument("--task", default=d.task, help="task to record (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=d.episodes, help="successful episodes to write "
                                                                    "(default: %(default)s)")
    p.add_argument("--out", default=d.out, metavar="DIR", help="output folder (default: data/<task>)")
    p.add_argument("--seed", type=int, default=d.seed, help="sim: attempt i uses scene seed SEED + i "
                                                            "(default: %(default)s)")
    p.add_argument("--image-size", type=int, nargs=2, default=d.image_size, metavar=("H", "W"),
                   help="sim camera resolution (default: %(default)s)")
    p.add_argument("--raw", action="store_true", help="store raw frames instead of JPEG")
    p.add_argument("--keep-failed", action="store_true", help="also write episodes whose expert failed")
    p.add_argument("--max-tries", type=int, default=d.max_tries, metavar="M",
                   help="sim: attempts before giving up (default: 2 * episodes + 5)")
    p.add_argument("--episode-len", type=int, default=d.episode_len, metavar="T",
                   help="steps per episode (default: the task's own)")
    args = p.parse_args(argv)
    for name in ("episodes", "max_tries", "episode_len"):
        value = getattr(args, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    if min(args.image_size) < 1:
        p.error(f"--image-size must be positive, got {args.image_size}")
    args.image_size = tuple(args.image_size)
    return Config(**vars(args))


def main(argv: Sequence[str] | None = None) -> int:
    cfg = parse_args(argv)
    if not cfg.sim:
        print("error: the real-robot mode needs robot.py, which lands in the next issue; use --sim for now",
              file=sys.stderr)
        return 2
    try:
        return record_sim(cfg)
    except KeyboardInterrupt:
        print(f"\ninterrupted: the episode being recorded was dropped; finished ones stay in {cfg.out_dir}",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
