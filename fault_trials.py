"""Fault and bad-input trials: what the hardware layer and the episode reader do with input they did not expect.

    python fault_trials.py fuzz                 # 10,000 cases each: status packets, CAN frames, episode files
    python fault_trials.py fuzz --cases 1000 --seed 3
    python fault_trials.py kill --trials 50     # kill -9 of teleop.py --sim at random moments of a recording
    python fault_trials.py kill --robot         # the same, recording on the emulated robot
    python fault_trials.py unplug --trials 40   # a servo adapter or cable, the CAN adapter, a camera, mid-episode

Each fuzz case must end in a correct result or the module's own error (ValueError for a corrupt status packet,
an ignored frame for the Tracer, EpisodeError for an episode file); any other exception is a crash, and a
case that runs longer than --case-timeout seconds is a hang. A corrupted input that reads without an error
but gives other values than the uncorrupted one is counted apart, as silent: no crash, but nothing noticed
either (HDF5 and JPEG carry no checksums; a status packet does). The report counts each and shows examples.

A kill trial records episodes with teleop.py (in sim, or on the emulated robot of tests/emulators.py) and
kills it with SIGKILL at a moment drawn uniformly over an unkilled run's duration; then every episode_N.hdf5
left must pass `episodes.py check` and read in full, and what else is left (hidden temporary files, which no
reader lists) is counted.

An unplug trial records one episode on a fresh emulated robot and pulls one device mid-episode: a servo
chain's USB adapter, a cable inside a daisy chain, the USB-CAN adapter or a camera. It must end in a fault
that names the device, a valid partial episode, and a zero base command within one control step of when the
driver can know (at once for a pulled adapter or camera; a silent servo only when its read times out).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path

import h5py
import numpy as np

import dynamixel
import robot
from episodes import CAMERA_NAMES, Episode, EpisodeError, EpisodeWriter, check_episode, counted


class Hang(BaseException):
    """Not an Exception, so that no `except Exception` in the code under test can swallow it."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise Hang in the main thread after `seconds` (SIGALRM; POSIX only)."""
    def alarm(signum, frame):
        raise Hang(f"no result after {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


OUTCOMES = ("ok", "refused", "silent")


def _in_child(case: Callable[[], str], timeout: float) -> str:
    """Run a case in a forked child, so that a crash inside a C library (a segfault) is counted, not fatal."""
    pid = os.fork()
    if pid == 0:  # the child: report the outcome through the exit status
        code = 9
        try:
            with time_limit(timeout):
                code = OUTCOMES.index(case())
        except Hang:
            code = 8
        except BaseException:
            code = 9
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        raise RuntimeError(f"the process died of signal {os.WTERMSIG(status)} (inside a C library)")
    code = os.WEXITSTATUS(status)
    if code == 8:
        raise Hang(f"no result after {timeout} s")
    if code == 9:
        raise RuntimeError("an exception that is not the module's own (rerun the case in-process to see it)")
    return OUTCOMES[code]


def run_cases(name: str, cases: Iterator[Callable[[], str]], timeout: float, isolate: bool = False) -> dict:
    """Run each case; a case returns 'ok' (a correct result), 'refused' (the module's own error) or 'silent'.
    With `isolate` each case runs in a forked child process."""
    counts = {"ok": 0, "refused": 0, "silent": 0, "crash": 0, "hang": 0}
    examples: list[str] = []
    start = time.perf_counter()
    for i, case in enumerate(cases):
        try:
            if isolate:
                counts[_in_child(case, timeout)] += 1
                continue
            with time_limit(timeout):
                counts[case()] += 1
        except Hang as e:
            counts["hang"] += 1
            if len(examples) < 5:
                examples.append(f"case {i}: {e}")
        except Exception as e:  # anything the module did not turn into its own error
            counts["crash"] += 1
            if len(examples) < 5:
                examples.append(f"case {i}: {type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}")
    return {"target": name, "cases": sum(counts.values()), **counts, "seconds": time.perf_counter() - start,
            "examples": examples}


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One random corruption: bit flips, a truncation, an extension, a byte inserted, removed or overwritten."""
    b = bytearray(data)
    kind = rng.integers(6)
    if kind == 0 and b:
        for _ in range(rng.integers(1, 4)):
            b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        b = b[:rng.integers(len(b) + 1)]
    elif kind == 2:
        b += rng.integers(0, 256, rng.integers(1, 8), dtype=np.uint8).tobytes()
    elif kind == 3:
        b.insert(int(rng.integers(len(b) + 1)), int(rng.integers(256)))
    elif kind == 4 and b:
        del b[rng.integers(len(b))]
    elif b:
        b[rng.integers(len(b))] = int(rng.integers(256))
    return bytes(b)


# -----------------------------------------------------------------------------
# status packets

def status_cases(n: int, rng: np.random.Generator) -> Iterator[Callable[[], str]]:
    """Random bytes, and mutations of valid status packets (stuffed ones among them)."""
    for i in range(n):
        dxl_id, error = int(rng.integers(0, 253)), int(rng.integers(0, 256))
        params = rng.integers(0, 256, rng.integers(0, 12), dtype=np.uint8).tobytes()
        if i % 7 == 0:
            params += b"\xff\xff\xfd"  # a body that needs stuffing
        valid = dynamixel.make_packet(dxl_id, dynamixel.STATUS, bytes([error]) + params)
        if i % 4 == 0:
            packet = rng.integers(0, 256, rng.integers(0, 40), dtype=np.uint8).tobytes()
        elif i % 4 == 1:
            packet = valid
        else:
            packet = mutate(valid, rng)

        def case(packet=packet, valid=valid, expected=(dxl_id, error, params)) -> str:
            try:
                result = dynamixel.parse_status(packet)
            except ValueError:
                if packet == valid:
                    raise AssertionError("a valid packet was refused") from None
                return "refused"
            if not (isinstance(result, tuple) and len(result) == 3 and isinstance(result[2], bytes)):
                raise AssertionError(f"not an (id, error, params) triple: {result!r}")
            if result != expected:
                if packet == valid:
                    raise AssertionError(f"parsed {result}, expected {expected}")
                return "silent"
            return "ok"
        yield case


# -----------------------------------------------------------------------------
# CAN frames

class _Tracer(robot.TracerBase):
    """The Tracer's frame handling without a bus: what its reader thread does with each received frame."""

    def __init__(self):  # no bus, no threads
        self.state, self._velocity, self._odometry = robot.TracerState(), (0.0, 0.0), (0.0, 0.0)
        self.stamps, self._last_feedback = {}, 0.0


def can_cases(n: int, rng: np.random.Generator) -> Iterator[Callable[[], str]]:
    """Frames of the Tracer's feedback IDs and of others, with random payloads of 0 to 8 bytes (and longer)."""
    tracer = _Tracer()
    ids = [robot.SYSTEM_STATE, robot.MOTION_STATE, robot.ODOMETRY, robot.MOTION_COMMAND, 0x0, 0x7FF]
    for i in range(n):
        arbitration_id = ids[i % len(ids)] if i % 3 else int(rng.integers(0, 0x800))
        data = rng.integers(0, 256, rng.integers(0, 9 if i % 50 else 64), dtype=np.uint8).tobytes()

        def case(arbitration_id=arbitration_id, data=data) -> str:
            taken = tracer.handle_frame(arbitration_id, data)
            v, w = tracer._velocity
            if not (np.isfinite(v) and np.isfinite(w) and abs(v) <= 32.768 and abs(w) <= 32.768):
                raise AssertionError(f"velocity out of the frame's range: {(v, w)}")
            return "ok" if taken else "refused"
        yield case


# -----------------------------------------------------------------------------
# episode files

def _episode(folder: Path) -> Path:
    rng = np.random.default_rng(0)
    with EpisodeWriter(folder, CAMERA_NAMES[:1], attrs={"task": "fuzz", "seed": 0}) as w:
        for _ in range(6):
            obs = {"qpos": rng.normal(size=14).astype(np.float32), "qvel": np.zeros(14, np.float32),
                   "effort": np.zeros(14, np.float32),
                   "images": {CAMERA_NAMES[0]: rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)}}
            w.add(obs, rng.normal(size=16))
    return w.path


def _read_all(path: Path) -> bytes:
    """Everything a trainer reads from an episode, as one byte string to compare."""
    with Episode(path) as ep:
        arrays = [ep.qpos, ep.qvel, ep.effort, ep.action]
        for a in arrays:
            if a.shape != (len(ep), a.shape[1]) or not np.issubdtype(a.dtype, np.floating):
                raise AssertionError(f"{a.shape} {a.dtype}: a bad array got through")
        for cam in ep.camera_names:
            for t in range(len(ep)):
                img = ep.image(cam, t)
                if img.ndim != 3 or img.dtype != np.uint8:
                    raise AssertionError(f"image {img.shape} {img.dtype} got through")
                arrays.append(img)
        attrs = sorted((str(k), repr(v)) for k, v in ep.attrs.items())  # names of any type a damaged file holds
        return b"".join(np.ascontiguousarray(a).tobytes() for a in arrays) + repr(attrs).encode()


def _edit(path: Path, rng: np.random.Generator) -> None:
    """A structural corruption through h5py: a dataset of another dtype or shape, one missing, an attr gone."""
    with h5py.File(path, "a") as f:
        keys = []
        f.visit(lambda k: keys.append(k) if isinstance(f[k], h5py.Dataset) else None)
        key = keys[rng.integers(len(keys))]
        kind = rng.integers(5)
        data = f[key][()]
        if kind == 0:
            del f[key]
        elif kind == 1:
            del f[key]
            f[key] = np.asarray(data).astype(np.int8) if np.asarray(data).dtype != object else np.zeros(3, np.int8)
        elif kind == 2:
            del f[key]
            shape = (int(rng.integers(0, 9)),) + tuple(int(rng.integers(1, 5)) for _ in range(rng.integers(3)))
            f[key] = np.zeros(shape)
        elif kind == 3:
            del f[key]
            f[key] = "not an array"
        else:
            for name in list(f.attrs):
                if rng.random() < 0.5:
                    del f.attrs[name]


@contextlib.contextmanager
def quiet_stderr() -> Iterator[None]:
    """Silence file descriptor 2: libjpeg reports every corrupt frame there, thousands of lines."""
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def episode_cases(n: int, rng: np.random.Generator, tmp: Path) -> Iterator[Callable[[], str]]:
    """Files truncated, bit-flipped or overwritten at random bytes, and structurally edited (dtypes, shapes)."""
    good_path = _episode(tmp / "good")
    good, expected = good_path.read_bytes(), _read_all(good_path)
    path = tmp / "case.hdf5"
    for i in range(n):
        if i % 3 == 2:
            path.write_bytes(good)
            _edit(path, rng)
        else:
            path.write_bytes(mutate(good, rng) if i % 3 == 0 else _corrupt_block(good, rng))

        def case(path=path) -> str:
            try:
                content = _read_all(path)
                problems = check_episode(path)
            except EpisodeError:
                return "refused"
            if problems:
                return "refused"
            return "ok" if content == expected else "silent"
        yield case


def _corrupt_block(data: bytes, rng: np.random.Generator) -> bytes:
    """A run of random bytes over a random part of the file, or the file cut short."""
    b = bytearray(data)
    if rng.random() < 0.3:
        return bytes(b[:rng.integers(len(b))])
    start, size = int(rng.integers(len(b))), int(rng.integers(1, 64))
    b[start:start + size] = rng.integers(0, 256, len(b[start:start + size]), dtype=np.uint8).tobytes()
    return bytes(b)


# -----------------------------------------------------------------------------
# kill -9 while recording

ROOT = Path(__file__).resolve().parent


# teleop.py on the emulated robot, in one process with the emulators (the virtual CAN bus is in-process)
_ROBOT_RECORDING = """
import sys
from pathlib import Path
import fault_trials, teleop
from tests.emulators import EmulatedRig
out = Path(sys.argv[1])
(out.parent / (out.name + "_rig")).mkdir(parents=True)
with EmulatedRig(out.parent / (out.name + "_rig"), video_seconds=120) as rig:  # outlasting a slow loop's 3 episodes
    rig.operate(fault_trials._leaders, fault_trials._push)
    config = rig.write_config(out.parent / (out.name + "_robot.json"))
    sys.exit(teleop.main(["--task", "kill", "--out", str(out), "--config", str(config), "--episodes", "3",
                          "--episode-len", "100", "--min-hz", "0"]))
"""


def _record(out: Path, on_robot: bool = False, log: Path | None = None) -> subprocess.Popen:
    """Start a recording into `out`; its stderr goes to `log` (or nowhere)."""
    command = (["-c", _ROBOT_RECORDING, str(out)] if on_robot else
               ["teleop.py", "--sim", "--task", "transfer_cube", "--episodes", "4", "--out", str(out),
                "--image-size", "24", "32", "--cameras", "cam_high"])
    with open(log or os.devnull, "wb") as err:
        return subprocess.Popen([sys.executable, *command], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)


def _tail(path: Path, lines: int = 20) -> str:
    """The last lines of a log, progress bars' carriage returns taken as line ends."""
    text = path.read_text(errors="replace").replace("\r", "\n") if path.exists() else ""
    return "\n".join([line for line in text.splitlines() if line.strip()][-lines:])


def kill_trials(trials: int, seed: int, on_robot: bool = False) -> dict:
    """SIGKILL teleop.py mid-recording `trials` times, in sim or on the emulated robot; count the episode files
    left that are corrupt."""
    rng = np.random.default_rng(seed)
    what = "teleop.py on the emulated robot" if on_robot else "teleop.py --sim"
    with tempfile.TemporaryDirectory() as tmp:
        start, log = time.perf_counter(), Path(tmp) / "full.log"
        proc = _record(Path(tmp) / "full", on_robot, log)
        try:
            rc = proc.wait(timeout=300)  # how long an unkilled recording takes
        except subprocess.TimeoutExpired:
            proc.kill()
            raise RuntimeError(f"{what}: an unkilled recording did not finish within 300 s") from None
        duration = time.perf_counter() - start
        if rc != 0 or not list((Path(tmp) / "full").glob("*.hdf5")):  # no duration to draw the kills over
            raise RuntimeError(f"{what}: the unkilled recording failed (exit status {rc}):\n{_tail(log)}")
        counts = {"trials": trials, "episodes_left": 0, "corrupt": 0, "temporary_files_left": 0}
        examples: list[str] = []
        for i in range(trials):
            out = Path(tmp) / f"trial_{i}"
            at = float(rng.uniform(0.0, duration))
            proc = _record(out, on_robot)
            time.sleep(at)
            proc.kill()
            proc.wait()
            files = sorted(out.glob("*.hdf5")) if out.exists() else []
            counts["episodes_left"] += len(files)
            for f in files:
                try:
                    problems = check_episode(f)
                    _read_all(f)
                except Exception as e:  # any failure to read a published episode counts
                    problems = [f"{type(e).__name__}: {e}"]
                if problems:
                    counts["corrupt"] += 1
                    examples.append(f"trial {i}, killed at {at:.2f} s: {f.name}: {problems[0]}")
            counts["temporary_files_left"] += len(list(out.glob(".episode-*"))) if out.exists() else 0
    return {"target": f"kill -9 of {what}", "run_seconds": duration, **counts, "examples": examples}


# -----------------------------------------------------------------------------
# unplugging a device mid-episode, on the emulated robot (tests/emulators.py)

UNPLUGS = ("servo USB adapter", "servo cable", "CAN adapter", "camera")
# control steps after an unplug before the driver can know of it: a pulled adapter or camera fails the next call
# at once (the OS reports it), a servo behind a pulled cable is only silent, known when its read times out
# (plus the driver's 5 ms read polling for a silent servo)
KNOWN_AFTER_STEPS = {"servo USB adapter": 0.0, "servo cable": (dynamixel.READ_TIMEOUT + 0.005) / robot.DT,
                     "CAN adapter": 0.0, "camera": 0.0}
ARMS = ("follower_left", "follower_right", "leader_left", "leader_right")


def _leaders(t: float) -> np.ndarray:
    """The operator's leader arms: every joint on a slow sine around the start pose."""
    return np.array([*robot.START_ARM_POSE, 0.5] * 2) + 0.2 * np.sin(2 * np.pi * 0.5 * t)


def _push(t: float) -> tuple[float, float]:
    return 0.2, 0.1


def _teleop(rig, folder: Path, steps: int, cameras: list) -> tuple[int, str]:
    """One recording with teleop.py in this process, against the rig; (exit status, what it printed to stderr).
    `cameras` collects the cameras it opens (tests.emulators.cameras_opened: each can be ended on cue)."""
    import io

    import teleop
    from tests.emulators import cameras_opened
    config = rig.write_config(folder / "robot.json")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), cameras_opened(cameras):
        rc = teleop.main(["--task", "unplug", "--out", str(folder / "out"), "--config", str(config),
                          "--episodes", "1", "--episode-len", str(steps), "--min-hz", "0"])
    return rc, err.getvalue()


def unplug_trial(kind: str, at: float, rng: np.random.Generator, folder: Path, steps: int) -> dict:
    """Record one episode on a fresh emulated robot and unplug `kind` `at` s into teleoperation (the rig's time:
    at its step at / DT, however fast the machine runs the loop)."""
    from tests.emulators import EmulatedRig
    camera = str(rng.choice(CAMERA_NAMES))
    # the videos play in wall-clock time from their opening: long enough for a loop ten times slower than 50 Hz
    with EmulatedRig(folder, video_seconds=10 + 10 * steps * robot.DT) as rig:
        onset: dict[str, float] = {}
        cameras: list = []
        if kind == "servo USB adapter":
            arm = str(rng.choice(ARMS))
            pull, device = rig.arms[arm].unplug, f"{arm} arm: serial port {rig.arms[arm].port} failed"
        elif kind == "servo cable":
            arm, first = str(rng.choice(ARMS)), int(rng.choice(robot.JOINT_IDS))
            pull = lambda: rig.arms[arm].unplug(first)  # noqa: E731
            device = f"{arm} arm: servo {first} on {rig.arms[arm].port}: no answer"
        elif kind == "CAN adapter":
            pull, device = rig.tracer.unplug, f"Tracer on {rig.channel}: the CAN interface failed"
        else:  # its video ends there and then
            pull = lambda: next(c for c in cameras if c.name == camera).end()  # noqa: E731
            device = f"camera {camera} ("

        def fault() -> None:
            pull()
            onset["t"] = time.monotonic()  # once pulled: an adapter's port closes when its emulator has stopped

        rig.operate(_leaders, _push, faults=[(at, fault)])
        rc, err = _teleop(rig, folder, steps, cameras)
        if kind == "camera":  # known when the camera's thread finds its reads failing
            onset["t"] = next((c.failed_at for c in cameras if c.name == camera and c.failed_at), None)
        received = zip(rig.tracer.command_times, rig.tracer.commands, strict=False)  # one may land between appends
        zeros = [t for t, c in received if c == (0.0, 0.0) and onset.get("t") is not None and t >= onset["t"]]
    files = sorted((folder / "out").glob("*.hdf5")) if (folder / "out").exists() else []
    partial = False
    if len(files) == 1 and not check_episode(files[0]):
        with Episode(files[0]) as ep:
            partial = bool(ep.attrs.get("partial")) and 0 < len(ep) < steps
    fault_line = next((line for line in err.splitlines() if line.startswith("fault: ")), "")
    return {"kind": kind, "at_s": at, "exit_status": rc, "fault": fault_line,
            "named": device in fault_line, "partial_episode_saved": partial,
            "onset_known": onset.get("t") is not None,
            "steps_to_zero": (zeros[0] - onset["t"]) / robot.DT if zeros else None,
            "reached_base": "no command reaches the base" not in err}


def unplug_trials(trials: int, seed: int, steps: int = 300) -> dict:
    """`trials` recordings on the emulated robot, each with one device unplugged at a moment drawn uniformly
    over the episode's middle; every one must end in a fault that names the device, a valid partial episode,
    and (but for the CAN adapter, which takes no more commands) a zero base command within one control step of
    when the driver can know of the unplug (KNOWN_AFTER_STEPS)."""
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for i in range(trials):
            kind = UNPLUGS[i % len(UNPLUGS)]
            (Path(tmp) / f"trial_{i}").mkdir()
            at = float(rng.uniform(0.1, 0.8) * steps * robot.DT)
            rows.append(unplug_trial(kind, at, rng, Path(tmp) / f"trial_{i}", steps))
    summary = {}
    for kind in UNPLUGS:
        mine = [r for r in rows if r["kind"] == kind]
        steps_to_zero = [r["steps_to_zero"] for r in mine if r["steps_to_zero"] is not None]
        known = KNOWN_AFTER_STEPS[kind]
        summary[kind] = {"trials": len(mine), "named": sum(r["named"] for r in mine),
                         "partial_saved": sum(r["partial_episode_saved"] for r in mine),
                         "zero_commands": len(steps_to_zero), "known_after_steps": known,
                         "within_one_step": sum(s <= known + 1.0 for s in steps_to_zero),
                         "max_steps_to_zero": max(steps_to_zero, default=None)}
    return {"target": "unplug mid-episode on the emulated robot", "episode_steps": steps, "summary": summary,
            "trials": rows}


# -----------------------------------------------------------------------------
# command line

def fuzz(cases: int, seed: int, timeout: float) -> list[dict]:
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        results = [run_cases("status packet parser", status_cases(cases, rng), timeout),
                   run_cases("Tracer CAN frames (refused: ignored)", can_cases(cases, rng), timeout)]
        with quiet_stderr():
            results.append(run_cases("episode reader", episode_cases(cases, rng, Path(tmp)), timeout, isolate=True))
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="trial", required=True)
    f = sub.add_parser("fuzz", help="random and mutated input into the parsers and the episode reader")
    f.add_argument("--cases", type=int, default=10_000, help="cases per target (default: %(default)s)")
    f.add_argument("--seed", type=int, default=0, help="seeds the cases (default: %(default)s)")
    f.add_argument("--case-timeout", type=float, default=5.0, help="seconds before a case counts as a hang")
    f.add_argument("--out", metavar="FILE", help="also write the results to this file, as JSON")
    k = sub.add_parser("kill", help="kill -9 of a sim recording at random moments; count corrupt files left")
    k.add_argument("--trials", type=int, default=50, help="kills (default: %(default)s)")
    k.add_argument("--seed", type=int, default=0, help="seeds the moments (default: %(default)s)")
    k.add_argument("--robot", action="store_true", help="record on the emulated robot instead of in sim")
    k.add_argument("--out", metavar="FILE", help="also write the results to this file, as JSON")
    u = sub.add_parser("unplug", help="unplug a servo adapter or cable, the CAN adapter or a camera mid-episode "
                                      "on the emulated robot")
    u.add_argument("--trials", type=int, default=40, help="recordings, the devices in turn (default: %(default)s)")
    u.add_argument("--seed", type=int, default=0, help="seeds the moments and the devices (default: %(default)s)")
    u.add_argument("--out", metavar="FILE", help="also write the results, every trial's record with them, to this "
                                                 "file, as JSON")
    args = p.parse_args(argv)
    if args.trial == "unplug":
        r = unplug_trials(args.trials, args.seed)
        if args.out:
            Path(args.out).write_text(json.dumps(r, indent=2))
        print(f"{r['target']}: {counted(args.trials, 'trial')}, {r['episode_steps']}-step episodes")
        ok = True
        for kind, c in r["summary"].items():
            known = f"{c['known_after_steps']:g} step" + ("" if c["known_after_steps"] == 1 else "s")
            zero = (f"zero base command in {c['zero_commands']}/{c['trials']}, within one control step of when "
                    f"the driver can know ({known}) in {c['within_one_step']} "
                    f"(max {c['max_steps_to_zero']:.2f} steps after the unplug)" if c["zero_commands"]
                    else "no zero command can reach the base (its own 0.5 s timeout stops it)")
            print(f"  {kind}: device named {c['named']}/{c['trials']}, partial episode saved "
                  f"{c['partial_saved']}/{c['trials']}, {zero}")
            ok &= c["named"] == c["partial_saved"] == c["trials"]
            ok &= kind == "CAN adapter" or c["within_one_step"] == c["trials"]
        for row in r["trials"]:
            if not (row["named"] and row["partial_episode_saved"]):
                print(f"  not as expected: {row}")
        return 0 if ok else 1
    if args.trial == "kill":
        r = kill_trials(args.trials, args.seed, args.robot)
        if args.out:
            Path(args.out).write_text(json.dumps(r, indent=2))
        print(f"{r['target']}: {counted(r['trials'], 'kill')} over a {r['run_seconds']:.1f} s recording; "
              f"{counted(r['episodes_left'], 'episode file')} left, {r['corrupt']} corrupt; "
              f"{counted(r['temporary_files_left'], 'hidden temporary file')} left (never listed as episodes)")
        for example in r["examples"]:
            print("  " + example)
        return 0 if r["corrupt"] == 0 else 1
    results = fuzz(args.cases, args.seed, args.case_timeout)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2))
    for r in results:
        crashes = f"{r['crash']} crash" + ("" if r["crash"] == 1 else "es")
        print(f"{r['target']}: {counted(r['cases'], 'case')}, {r['ok']} read correctly, {r['refused']} refused with "
              f"the module's own error, {r['silent']} read without error but changed, {crashes}, "
              f"{counted(r['hang'], 'hang')} ({r['seconds']:.1f} s)")
        for example in r["examples"]:
            print("  " + example.replace("\n", "\n    "))
    return 0 if all(r["crash"] == 0 and r["hang"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
