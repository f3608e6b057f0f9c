"""The ALOHA HDF5 episode format: a streaming writer, a lazy reader, validation and a small CLI.

One file per episode, `episode_N.hdf5`, laid out so that the reference ALOHA code reads our files
and we read its files:

    attrs                           sim (bool), compress (bool), plus extras (task, seed, success, ...)
    /observations/qpos|qvel|effort  (T, 14) float32
    /observations/images/<cam>      (T, H, W, 3) uint8 raw, or (T, P) uint8 JPEG (or PNG) bytes zero-padded to P
    /compress_len                   (n_cams, T) float32 true JPEG lengths (compressed files only)
    /action                         (T, 14) float32 arm targets, qpos layout
    /base_action                    (T, 2) float32 [linear m/s, angular rad/s]

Row t pairs the observation taken before action t. Reference files may lack effort, base_action or
the compress attr; those read as zeros and as raw images. Compressed frames are JPEG (quality 50, as ALOHA
records) or, with image_codec "png", lossless PNG: the reference reader's cv2.imdecode takes either, and small
flat-shaded sim renders lose their small objects to JPEG's chroma subsampling (a 2-pixel red cube at 60x80
turns dark grey) while PNG stores them exactly, in fewer bytes.

    python episodes.py info DIR [DIR ...]         # summary of each folder, with a digest of its data
    python episodes.py check DIR [DIR ...]        # validate every file, exit 1 if any is bad
    python episodes.py video FILE [--out PATH]    # mp4 (H.264) of the cameras and a png of the actions

LeRobot datasets have their own command, `python lerobot_format.py export|import`: that module builds on
this one, and this one imports nothing of the project.
"""

import argparse
import contextlib
import errno
import faulthandler
import hashlib
import itertools
import os
import re
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from fractions import Fraction
from functools import cached_property
from pathlib import Path
from typing import NoReturn

import cv2
import h5py
import numpy as np

DT = 0.02  # control period (50 Hz), shared by the whole project
CAMERA_NAMES = ("cam_high", "cam_left_wrist", "cam_right_wrist")
IMAGE_CODECS = {"jpeg": ".jpg", "png": ".png"}  # how compressed frames are encoded (cv2.imdecode reads both)
JOINT_NAMES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
STATE_NAMES = tuple(f"{side}_{name}" for side in ("left", "right") for name in (*JOINT_NAMES, "gripper"))
ACTION_NAMES = STATE_NAMES + ("base_linear", "base_angular")
STATE_DIM, ACTION_DIM = len(STATE_NAMES), len(ACTION_NAMES)  # 14, 16


class EpisodeError(ValueError):
    """A bad episode file, or bad data for one; the message names the file and the key."""


def _reason(e: BaseException) -> str:
    """An exception as one line, so CLI errors stay one line."""
    return " ".join(str(e).split()) or type(e).__name__


def counted(n: int, noun: str) -> str:
    """"1 file", "2 files": a count and its noun, for messages."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


# -----------------------------------------------------------------------------
# writing


class EpisodeWriter:
    """Streaming writer: one step at a time, atomic on close.

    Raw images stream into resizable datasets of a hidden temporary file in out_dir. JPEG bytes are
    encoded on add() but kept in memory, because the padded width P is only known at the end. close()
    gives the finished file the first free episode_N.hdf5 name without ever replacing a file, so no
    reader ever sees a half-written episode. `attrs` stays an open dict until close(), so a result
    known only at the end (e.g. attrs["success"]) can still be recorded.
    """

    def __init__(self, out_dir: str | Path, camera_names: Sequence[str], *, compress: bool = True,
                 jpeg_quality: int = 50, image_codec: str = "jpeg", sim: bool = True, attrs: dict | None = None):
        self.out_dir = Path(out_dir)
        self.camera_names = tuple(camera_names)
        if not self.camera_names or len(set(self.camera_names)) != len(self.camera_names):
            raise EpisodeError(f"{self.out_dir}: camera_names must be unique and not empty: {camera_names!r}")
        if not 0 <= jpeg_quality <= 100:
            raise EpisodeError(f"{self.out_dir}: jpeg_quality must be in 0..100, got {jpeg_quality}")
        if image_codec not in IMAGE_CODECS:
            raise EpisodeError(f"{self.out_dir}: image_codec must be one of {list(IMAGE_CODECS)}, got {image_codec!r}")
        self.compress, self.jpeg_quality, self.sim = bool(compress), int(jpeg_quality), bool(sim)
        self.image_codec = image_codec
        self.attrs = dict(attrs or {})
        if {"sim", "compress", "image_codec"} & self.attrs.keys():
            raise EpisodeError(f"{self.out_dir}: attrs 'sim', 'compress' and 'image_codec' are set by the writer "
                               "itself")
        self.path: Path | None = None  # the final episode file, once closed
        self._done = False
        self._shape: tuple[int, int, int] | None = None  # image shape, fixed by the first step
        self._vectors: dict[str, list[np.ndarray]] = {k: [] for k in ("qpos", "qvel", "effort", "action")}
        self._jpegs: dict[str, list[np.ndarray]] = {cam: [] for cam in self.camera_names}
        self.out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(self.out_dir)
        fd, tmp = tempfile.mkstemp(prefix=f".episode-{os.getpid()}-", suffix=".hdf5.tmp", dir=self.out_dir)
        os.close(fd)
        self._tmp = Path(tmp)
        try:
            self._file = h5py.File(self._tmp, "w", rdcc_nbytes=2 << 20)
            # creation order is kept so that compress_len rows follow the cameras as written
            self._images = self._file.create_group("observations/images", track_order=True)
            self._write_attrs()  # fail now on an attr HDF5 cannot store, not after a whole episode
        except BaseException:
            self.discard()
            raise

    def __len__(self) -> int:
        return len(self._vectors["qpos"])

    def add(self, obs: dict, action: np.ndarray) -> None:
        """Append one step: the observation taken before `action`, and the (16,) action itself.

        Everything is validated before anything is stored, so a rejected step changes nothing.
        """
        if self._done:
            raise EpisodeError(f"{self.out_dir}: add() after close() or discard()")
        if not isinstance(obs, dict):
            raise EpisodeError(f"{self.out_dir}: obs must be a dict, got {type(obs).__name__}")
        vectors = {}
        for key in ("qpos", "qvel", "effort"):
            if key not in obs:
                raise EpisodeError(f"{self.out_dir}: obs has no '{key}' (keys: {sorted(obs)})")
            vectors[key] = self._vector(f"obs['{key}']", obs[key], STATE_DIM)
        vectors["action"] = self._vector("action", action, ACTION_DIM)
        frames = self._frames(obs.get("images"))

        t = len(self)
        if self.compress:
            jpegs = {cam: self._encode(cam, img) for cam, img in frames.items()}
            for cam, buf in jpegs.items():
                self._jpegs[cam].append(buf)
        else:
            for cam, img in frames.items():
                ds = self._images[cam]
                ds.resize(t + 1, axis=0)  # from len(self), so a step that failed halfway is overwritten
                ds[t] = img
        for key, value in vectors.items():
            self._vectors[key].append(value)

    def _vector(self, field: str, value, size: int) -> np.ndarray:
        arr = np.asarray(value)
        numeric = np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
        if arr.shape != (size,) or not numeric:
            raise EpisodeError(f"{self.out_dir}: {field} must be a ({size},) numeric array, "
                               f"got shape {arr.shape} dtype {arr.dtype}")
        return arr.astype(np.float32)

    def _encode(self, cam: str, img: np.ndarray) -> np.ndarray:
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_codec == "jpeg" else []
        ok, buf = cv2.imencode(IMAGE_CODECS[self.image_codec], img, params)
        if not ok:
            raise EpisodeError(f"{self.out_dir}: {self.image_codec} encoding failed for obs['images']['{cam}']")
        return buf.reshape(-1)

    def _frames(self, images) -> dict[str, np.ndarray]:
        if not isinstance(images, Mapping):
            raise EpisodeError(f"{self.out_dir}: obs['images'] must be a dict camera -> HxWx3 uint8 image")
        shape = self._shape
        frames = {}
        for cam in self.camera_names:
            if cam not in images:
                raise EpisodeError(f"{self.out_dir}: obs['images'] has no '{cam}' (has: {sorted(images)})")
            img = images[cam]
            field = f"obs['images']['{cam}']"
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                got = f"shape {img.shape} dtype {img.dtype}" if isinstance(img, np.ndarray) else type(img)
                raise EpisodeError(f"{self.out_dir}: {field} must be an HxWx3 uint8 array, got {got}")
            shape = shape or img.shape
            if img.shape != shape:
                raise EpisodeError(f"{self.out_dir}: {field} has shape {img.shape}, expected {shape} "
                                   "like every other image of this episode")
            frames[cam] = img
        if self._shape is None:
            self._shape = shape
            if not self.compress:
                for cam in self.camera_names:
                    self._images.create_dataset(cam, shape=(0, *shape), maxshape=(None, *shape),
                                                dtype=np.uint8, chunks=(1, *shape))
        return frames

    def _write_attrs(self) -> None:
        self._file.attrs["sim"] = self.sim
        self._file.attrs["compress"] = self.compress
        if self.compress:
            self._file.attrs["image_codec"] = self.image_codec
        for key, value in self.attrs.items():
            try:
                self._file.attrs[key] = value
            except (TypeError, ValueError) as e:
                raise EpisodeError(f"{self.out_dir}: attr {key!r}={value!r} cannot be stored in HDF5 "
                                   f"({_reason(e)})") from None

    def _finish(self) -> None:
        """Write what was held in memory: the numeric arrays, the padded JPEGs and their lengths."""
        T, f = len(self), self._file
        for key in ("qpos", "qvel", "effort"):
            f.create_dataset(f"observations/{key}", data=np.stack(self._vectors[key]))
        action = np.stack(self._vectors["action"])
        f.create_dataset("action", data=action[:, :STATE_DIM])
        f.create_dataset("base_action", data=action[:, STATE_DIM:])
        if self.compress:
            pad = max(buf.size for bufs in self._jpegs.values() for buf in bufs)
            lengths = np.zeros((len(self.camera_names), T), np.float32)
            for i, cam in enumerate(self.camera_names):
                data = np.zeros((T, pad), np.uint8)
                for t, buf in enumerate(self._jpegs[cam]):
                    data[t, :buf.size] = buf
                    lengths[i, t] = buf.size
                self._images.create_dataset(cam, data=data, chunks=(1, pad))
            f.create_dataset("compress_len", data=lengths)
        else:
            for ds in self._images.values():
                ds.resize(T, axis=0)
        self._write_attrs()

    def close(self) -> Path:
        """Finish the file and publish it as the first free episode_N.hdf5; returns that path."""
        if self.path is not None:
            return self.path
        if self._done:
            raise EpisodeError(f"{self.out_dir}: close() after discard()")
        if not len(self):
            self.discard()
            raise EpisodeError(f"{self.out_dir}: no steps were added, so no episode was written")
        try:
            self._finish()
            self._file.close()
            with open(self._tmp, "rb+") as fh:  # data on disk before the name points at it
                os.fsync(fh.fileno())
            make_readable(self._tmp)  # mkstemp made it owner-only; an episode gets the mode of every other output
            self.path = _publish(self._tmp, self.out_dir)
            self._tmp.unlink(missing_ok=True)
        except BaseException:
            self.discard()
            raise
        self._done = True
        self._vectors, self._jpegs = {}, {}
        return self.path

    def discard(self) -> None:
        """Drop the episode and leave nothing on disk. No effect after a successful close()."""
        if self._done:
            return
        self._done = True
        self._vectors, self._jpegs = {}, {}
        with contextlib.suppress(Exception):  # it is being thrown away: a failing flush does not matter
            self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # any exception, KeyboardInterrupt included: drop the episode and let it propagate
            self.discard()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temporaries(out_dir: Path) -> list[Path]:
    """Delete the hidden temporary files that recorders killed mid-episode (SIGKILL, power loss) left in out_dir:
    each is named after its writer's process, and only those of processes no longer alive go. No reader lists
    them; this only keeps them from piling up."""
    removed = []
    for path in out_dir.glob(".episode-*-*.hdf5.tmp"):
        pid = path.name.split("-")[1]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


# hard links unsupported: FAT/exFAT drives and some network shares answer with one of these
_NO_HARD_LINKS = {errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.ENOSYS, errno.EMLINK}


def _publish(tmp: Path, out_dir: Path) -> Path:
    """Give the finished tmp file the first free episode_N.hdf5 name, never replacing a file."""
    for n in itertools.count():
        final = out_dir / f"episode_{n}.hdf5"
        try:
            os.link(tmp, final)  # atomic, and fails if the name is taken (e.g. by a parallel recorder)
            return final
        except FileExistsError:
            continue
        except OSError as e:
            if e.errno not in _NO_HARD_LINKS:
                raise
        # no hard links: reserve the name exclusively, then atomically replace the empty placeholder
        try:
            os.close(os.open(final, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            continue
        try:
            os.replace(tmp, final)
        except BaseException:
            final.unlink(missing_ok=True)
            raise
        return final


# -----------------------------------------------------------------------------
# reading


class Episode:
    """Read one episode file lazily: arrays on demand, one timestep's images without decoding the rest.

    The file's structure is validated on open, so a bad file fails here with the key that is wrong,
    not deep inside a training loop.
    """

    def __init__(self, path: str | Path, cameras: Sequence[str] | None = None,
                 skip_cameras: Sequence[str] = ()):
        self.path = Path(path)
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as e:
            raise EpisodeError(f"{self.path}: not a readable HDF5 file ({_reason(e)})") from None
        try:
            self._validate(cameras, skip_cameras)
        except (OSError, KeyError, RuntimeError) as e:  # h5py's errors on a damaged file
            self._file.close()
            raise EpisodeError(f"{self.path}: damaged file ({_reason(e)})") from None
        except BaseException:
            self._file.close()
            raise

    def _fail(self, key: str, what: str) -> NoReturn:
        raise EpisodeError(f"{self.path}: /{key} {what}")

    def _dataset(self, key: str) -> h5py.Dataset:
        ds = self._file.get(key)
        if not isinstance(ds, h5py.Dataset):
            self._fail(key, "is missing" if ds is None else "is not a dataset")
        return ds

    def _validate(self, cameras: Sequence[str] | None, skip_cameras: Sequence[str]) -> None:
        f = self._file
        self.attrs = {k: v.item() if isinstance(v, np.generic) else v for k, v in f.attrs.items()}
        self.sim = bool(self.attrs.get("sim", False))
        self.compressed = bool(self.attrs.get("compress", False))

        qpos = self._dataset("observations/qpos")
        if qpos.ndim != 2 or qpos.shape[1] != STATE_DIM:
            self._fail("observations/qpos", f"has shape {qpos.shape}, expected (T, {STATE_DIM})")
        self._len = T = qpos.shape[0]
        if T == 0:
            self._fail("observations/qpos", "has no timesteps")
        for key, width, required in (("observations/qvel", STATE_DIM, False), ("action", STATE_DIM, True),
                                     ("observations/effort", STATE_DIM, False), ("base_action", 2, False)):
            if required or key in f:
                shape = self._dataset(key).shape
                if shape != (T, width):
                    self._fail(key, f"has shape {shape}, expected ({T}, {width}) (T from /observations/qpos)")

        group = f.get("observations/images")
        if not isinstance(group, h5py.Group) or not len(group):
            self._fail("observations/images", "is missing or holds no cameras")
        self._file_cameras = list(group)  # order of the image group: the row order of compress_len
        expected = f"({T}, P) uint8 JPEG bytes" if self.compressed else f"({T}, H, W, 3) uint8"
        # the datasets are kept: looking one up by its path costs 25 times the read of a frame
        self._image_datasets: dict[str, h5py.Dataset] = {}
        for cam in self._file_cameras:
            key = f"observations/images/{cam}"
            ds = self._image_datasets[cam] = self._dataset(key)
            rank_ok = ds.ndim == 2 if self.compressed else ds.ndim == 4 and ds.shape[3] == 3
            if not rank_ok or ds.shape[0] != T or ds.dtype != np.uint8:
                self._fail(key, f"has shape {ds.shape} dtype {ds.dtype}, expected {expected} "
                                f"(attr compress={self.compressed})")

        self._compress_len = None
        if self.compressed and "compress_len" in f:
            ds = self._dataset("compress_len")
            if ds.shape != (len(self._file_cameras), T):
                self._fail("compress_len", f"has shape {ds.shape}, expected ({len(self._file_cameras)}, {T}) "
                                           f"for cameras {self._file_cameras}")
            try:
                self._compress_len = ds[()].astype(np.int64)
            except (OSError, ValueError, TypeError) as e:  # a damaged datatype h5py cannot map (found by fuzzing)
                self._fail("compress_len", f"cannot be read ({_reason(e)})")

        for cam in cameras or ():
            if cam not in self._file_cameras:
                raise EpisodeError(f"{self.path}: no camera {cam!r}; the file has {self._file_cameras}")
        chosen = self._file_cameras if cameras is None else list(cameras)
        self.camera_names = [cam for cam in chosen if cam not in skip_cameras]
        if not self.camera_names:
            self._fail("observations/images", f"has no cameras left after skipping {list(skip_cameras)}")

    def __len__(self) -> int:
        return self._len

    def _array(self, key: str, width: int) -> np.ndarray:
        if key not in self._file:
            return np.zeros((len(self), width), np.float32)
        try:
            return np.asarray(self._file[key][()], dtype=np.float32)
        except (OSError, ValueError, TypeError) as e:  # damaged storage, or a datatype h5py cannot map
            raise EpisodeError(f"{self.path}: cannot read /{key} ({_reason(e)})") from None

    @cached_property
    def qpos(self) -> np.ndarray:
        return self._array("observations/qpos", STATE_DIM)

    @cached_property
    def qvel(self) -> np.ndarray:
        return self._array("observations/qvel", STATE_DIM)

    @cached_property
    def effort(self) -> np.ndarray:
        return self._array("observations/effort", STATE_DIM)

    @cached_property
    def base_action(self) -> np.ndarray:
        """(T, 2) [linear m/s, angular rad/s]; zeros for files without a base (static ALOHA, sim)."""
        return self._array("base_action", 2)

    @cached_property
    def action(self) -> np.ndarray:
        """(T, 16): the 14 arm targets followed by the base action."""
        return np.concatenate([self._array("action", STATE_DIM), self.base_action], axis=1)

    @cached_property
    def image_shape(self) -> tuple[int, int, int]:
        return tuple(self.image(self.camera_names[0], 0).shape)

    def image(self, cam: str, t: int) -> np.ndarray:
        """Camera `cam` at step t as HxWx3 uint8; reads and decodes that frame only."""
        if cam not in self._file_cameras:
            raise EpisodeError(f"{self.path}: no camera {cam!r}; the file has {self._file_cameras}")
        if not 0 <= t < len(self):
            raise IndexError(f"{self.path}: t={t} is out of range for an episode of {counted(len(self), 'step')}")
        key = f"observations/images/{cam}"
        try:
            data = self._image_datasets[cam][t]
        except (OSError, ValueError, TypeError) as e:
            raise EpisodeError(f"{self.path}: cannot read /{key} at t={t} ({_reason(e)})") from None
        if not self.compressed:
            return data
        n = data.size
        if self._compress_len is not None:
            n = int(self._compress_len[self._file_cameras.index(cam), t])
            # a length that does not end on the JPEG EOI marker is not trusted (reference files do not
            # record which camera each compress_len row belongs to): the marker ends the stream anyway
            if not (2 <= n <= data.size and data[n - 2] == 0xFF and data[n - 1] == 0xD9):
                n = data.size
        try:
            img = cv2.imdecode(data[:n], cv2.IMREAD_COLOR)
        except cv2.error:
            img = None
        if img is None:
            raise EpisodeError(f"{self.path}: /{key} frame t={t} (camera {cam}) is not a decodable JPEG")
        return img

    def images(self, t: int) -> dict[str, np.ndarray]:
        """Every chosen camera at step t."""
        return {cam: self.image(cam, t) for cam in self.camera_names}

    def all_images(self, cam: str) -> np.ndarray:
        """(T, H, W, 3) uint8 frames of one camera, e.g. for a video."""
        frames = [self.image(cam, t) for t in range(len(self))]
        if any(frame.shape != frames[0].shape for frame in frames):
            raise EpisodeError(f"{self.path}: /observations/images/{cam} frames differ in shape")
        return np.stack(frames)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "Episode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_episode(path: str | Path, cameras: Sequence[str] | None = None) -> dict:
    """A whole episode in memory: numeric arrays, all frames per camera, and the root attrs."""
    with Episode(path, cameras) as ep:
        return {"qpos": ep.qpos, "qvel": ep.qvel, "effort": ep.effort, "action": ep.action, "attrs": ep.attrs,
                "images": {cam: ep.all_images(cam) for cam in ep.camera_names}}


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def find_episodes(dirs: str | Path | Sequence[str | Path]) -> list[Path]:
    """Every *.hdf5 under the folder(s), recursively, in natural order (episode_2 before episode_10).

    A path to a single .hdf5 file is taken as it is.
    """
    if isinstance(dirs, str | os.PathLike):
        dirs = [dirs]
    found = []
    for folder in map(Path, dirs):
        if folder.is_file() and folder.suffix == ".hdf5":
            found.append(folder)
            continue
        if not folder.is_dir():
            raise EpisodeError(f"{folder}: no such folder")
        paths = sorted((p for p in folder.rglob("*.hdf5") if p.is_file()), key=_natural_key)
        if not paths:
            raise EpisodeError(f"{folder}: no *.hdf5 episodes in this folder")
        found += paths
    return found


DIGEST_BLOCK_BYTES = 64 << 20  # digest reads a dataset this many bytes of rows at a time


def _dataset_names(f: h5py.File) -> list[str]:
    names: list[str] = []
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return sorted(names)


def digest(folder: str | Path) -> str:
    """SHA-256 of every episode's datasets (name, dtype, shape, values) in the folder, in episode order.

    What a policy trains on, and nothing else: a re-recording of the same scenes gives the same digest
    whatever its files' timestamps, HDF5 chunking or folder, so a result can name the data it came from.
    """
    folder = Path(folder)
    h = hashlib.sha256()
    for path in find_episodes(folder):
        h.update(str(path.relative_to(folder) if path != folder else path.name).encode() + b"\0")
        try:
            with h5py.File(path, "r") as f:
                for name in _dataset_names(f):
                    ds = f[name]
                    h.update(f"{name}|{ds.dtype.str}|{ds.shape}".encode() + b"\0")
                    # a block of rows at a time, so raw 480x640 frames need not all be in memory at once
                    rows = max(1, DIGEST_BLOCK_BYTES // max(1, ds.dtype.itemsize * int(np.prod(ds.shape[1:]))))
                    for start in range(0, ds.shape[0] if ds.ndim else 1, rows):
                        block = ds[start:start + rows] if ds.ndim else ds[()]
                        h.update(np.ascontiguousarray(block).tobytes())
        except (OSError, KeyError, RuntimeError, ValueError, TypeError) as e:
            raise EpisodeError(f"{path}: cannot be read for its digest ({_reason(e)})") from None
    return h.hexdigest()


def check_episode(path: str | Path) -> list[str]:
    """Every problem found in one file (empty list = fine); decodes every frame and looks for NaN/inf."""
    try:
        ep = Episode(path)
    except EpisodeError as e:
        return [str(e)]
    problems = []
    with ep:
        try:
            for name, names in (("qpos", STATE_NAMES), ("qvel", STATE_NAMES), ("effort", STATE_NAMES),
                                ("action", ACTION_NAMES)):
                bad = ~np.isfinite(getattr(ep, name))
                if bad.any():
                    t, d = np.argwhere(bad)[0]
                    problems.append(f"{ep.path}: {name} has {counted(int(bad.sum()), 'NaN/inf value')} "
                                    f"(first at t={t}, {names[d]})")
            shapes: dict[tuple, str] = {}
            for cam in ep.camera_names:
                failed = []
                for t in range(len(ep)):
                    try:
                        shapes.setdefault(ep.image(cam, t).shape, f"{cam} t={t}")
                    except EpisodeError:
                        failed.append(t)
                if failed:
                    problems.append(f"{ep.path}: /observations/images/{cam}: {len(failed)} of "
                                    f"{counted(len(ep), 'frame')} cannot be read or decoded (first at t={failed[0]})")
            if len(shapes) > 1:
                problems.append(f"{ep.path}: images differ in shape: "
                                + ", ".join(f"{shape} at {where}" for shape, where in shapes.items()))
        except EpisodeError as e:
            problems.append(str(e))
    return problems


def check_episode_isolated(path: str | Path) -> list[str]:
    """check_episode in a forked child process (on POSIX), so that a file damaged in a way that crashes the
    HDF5 library (it has no defence against every corruption) is reported as a problem, not a dead checker."""
    if not hasattr(os, "fork"):
        return check_episode(path)
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: the problems go back as lines through the pipe
        code = 0
        faulthandler.disable()  # a crash here is reported by the parent, not dumped to the terminal or a core
        with contextlib.suppress(ImportError, ValueError, OSError):
            import resource
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        try:
            os.close(read_end)
            with os.fdopen(write_end, "w") as out:
                out.write("\n".join(p.replace("\n", " ") for p in check_episode(path)))
        except BaseException:
            code = 1
        os._exit(code)
    os.close(write_end)
    with os.fdopen(read_end) as pipe:
        text = pipe.read()
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        return [f"{path}: reading it crashed the HDF5 library (signal {os.WTERMSIG(status)}): the file is damaged"]
    if os.WEXITSTATUS(status):
        return check_episode(path)  # an error in the child: again here, where its traceback reaches the user
    return text.splitlines()


# -----------------------------------------------------------------------------
# command line


def _human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000:
            return f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"


def _one_or_mixed(values: set) -> str:
    return " | ".join(sorted(map(str, values))) + ("  (mixed!)" if len(values) > 1 else "")


def _info(dirs: Sequence[str]) -> None:
    for folder in dirs:
        paths = find_episodes(folder)
        lengths, cameras, shapes, kinds, sims, partial = [], set(), set(), set(), set(), 0
        lo, hi = np.full(ACTION_DIM, np.inf), np.full(ACTION_DIM, -np.inf)
        for path in paths:
            with Episode(path) as ep:
                lengths.append(len(ep))
                cameras.add(", ".join(ep.camera_names))
                shapes.add("x".join(map(str, ep.image_shape)))
                kinds.add(f"{ep.attrs.get('image_codec', 'jpeg').upper()}-compressed" if ep.compressed else "raw")
                sims.add(ep.sim)
                partial += bool(ep.attrs.get("partial"))
                lo, hi = np.minimum(lo, ep.action.min(0)), np.maximum(hi, ep.action.max(0))
        steps = sum(lengths)
        size = sum(path.stat().st_size for path in paths)
        print(f"{folder}: {counted(len(paths), 'episode')}, {counted(steps, 'step')} "
              f"({steps * DT:.1f} s at {1 / DT:.0f} Hz), {_human_bytes(size)} on disk")
        print(f"  length   min {min(lengths)}  mean {np.mean(lengths):.1f}  max {max(lengths)}")
        print(f"  cameras  {_one_or_mixed(cameras)}")
        print(f"  images   {_one_or_mixed(shapes)}, {_one_or_mixed(kinds)}")
        print(f"  sim      {_one_or_mixed(sims)}")
        print(f"  digest   sha256 {digest(folder)} (of the datasets: equal for the same demonstrations)")
        if partial:
            print(f"  partial  {partial} (cut short by a hardware fault while recording; training skips them)")
        print(f"  {'action':<20}{'min':>10}{'max':>10}")
        for name, a, b in zip(ACTION_NAMES, lo, hi, strict=True):
            print(f"  {name:<20}{a:>10.4f}{b:>10.4f}")


def _check(dirs: Sequence[str]) -> int:
    checked = bad = unusable = 0
    for folder in dirs:
        try:
            paths = find_episodes(folder)
        except EpisodeError as e:
            print(f"error: {e}", file=sys.stderr)
            unusable += 1
            continue
        for path in paths:
            checked += 1
            problems = check_episode_isolated(path)
            if problems:
                bad += 1
                print("\n".join(f"BAD {problem}" for problem in problems))
            else:
                with Episode(path) as ep:
                    print(f"OK  {path}" + ("  (partial: cut short by a fault)" if ep.attrs.get("partial") else ""))
    missing = f", {counted(unusable, 'folder')} missing or empty" if unusable else ""
    print(f"{counted(checked, 'file')} checked, {bad} bad{missing}")
    return 1 if bad or unusable else 0


def _plot_actions(ep: Episode, out: Path) -> None:
    """A grid of the 16 action dimensions over time, with qpos drawn under the 14 arm targets."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # here, so `import episodes` stays light
    from matplotlib.figure import Figure

    time, action, qpos = np.arange(len(ep)) * DT, ep.action, ep.qpos
    fig = Figure(figsize=(16, 11), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 4, sharex=True).ravel()
    for i, (ax, name) in enumerate(zip(axes, ACTION_NAMES, strict=True)):
        if i < STATE_DIM:
            ax.plot(time, qpos[:, i], color="0.6", lw=1, label="qpos")
        ax.plot(time, action[:, i], lw=1, label="action")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7)
    for ax in axes[-4:]:
        ax.set_xlabel("time (s)", fontsize=8)
    fig.suptitle(f"{ep.path.name}: {counted(len(ep), 'step')}")
    fig.savefig(out, dpi=80)


# What the encoders are called in FFmpeg (PyAV), and their settings: a keyframe every 2 frames, as LeRobot's
# datasets use, so a loader seeking to any frame decodes at most one frame before it.
VIDEO_CODECS = {"h264": ("libx264", {"crf": "18", "g": "2", "preset": "fast"}),
                "av1": ("libsvtav1", {"crf": "30", "g": "2", "preset": "8"})}


def make_readable(path: Path) -> None:
    """Give a file or folder made by mkstemp or mkdtemp (owner-only) the mode a plain open or mkdir gives."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, (0o777 if path.is_dir() else 0o666) & ~mask)


class VideoWriter:
    """RGB frames into an MP4 (H.264 or AV1, yuv420p) through PyAV: what browsers and dataset viewers play.

    Frame i is stamped i / fps exactly, so a reader finds a frame by its time. `seekable`: a key frame every
    second frame, so that a dataset reader decodes any frame at once (LeRobot's setting); otherwise the
    encoder's own spacing, for a video a person watches from the start (several times smaller). The file
    appears only when closed: it is written beside its path under a temporary name, then renamed; discard()
    removes it.
    """

    def __init__(self, out: str | Path, fps: float = 1 / DT, codec: str = "h264", seekable: bool = True):
        import av  # here, so `import episodes` stays light

        if codec not in VIDEO_CODECS:
            raise EpisodeError(f"{out}: unknown video codec {codec!r}: expected one of {', '.join(VIDEO_CODECS)}")
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration at level 3
        self.out, self.fps, self.codec, self.frames, self._av = Path(out), fps, codec, 0, av
        self.seekable = seekable
        fd, tmp = tempfile.mkstemp(suffix=".mp4", prefix=f".{self.out.stem}.", dir=self.out.parent)
        os.close(fd)
        self._tmp, self._stream = Path(tmp), None
        try:
            self._container = av.open(str(self._tmp), "w", format="mp4")
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise

    def write(self, rgb: np.ndarray) -> None:
        av = self._av
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if self._stream is None:
            h, w = rgb.shape[:2]
            encoder, options = VIDEO_CODECS[self.codec]
            options = options if self.seekable else {k: v for k, v in options.items() if k != "g"}
            rate = Fraction(self.fps).limit_denominator(1000)
            self._stream = self._container.add_stream(encoder, rate=rate)
            self._stream.width, self._stream.height = w + w % 2, h + h % 2  # yuv420p: even sizes only
            self._stream.pix_fmt, self._stream.time_base, self._stream.options = "yuv420p", 1 / rate, options
            self.size = (h, w)
        if rgb.shape != (*self.size, 3):
            raise EpisodeError(f"{self.out}: frame {self.frames} is {rgb.shape}, the first was {(*self.size, 3)}")
        if self._stream.height != rgb.shape[0] or self._stream.width != rgb.shape[1]:
            rgb = np.pad(rgb, ((0, self._stream.height - rgb.shape[0]), (0, self._stream.width - rgb.shape[1]),
                               (0, 0)), mode="edge")
        frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        frame.pts = self.frames
        self._container.mux(self._stream.encode(frame))
        self.frames += 1

    @property
    def bytes(self) -> int:
        """The size written so far (the muxer writes as it goes; the index comes at close)."""
        return self._tmp.stat().st_size

    def close(self) -> Path:
        try:
            if self._stream is None:
                raise EpisodeError(f"{self.out}: no frames to write")
            self._container.mux(self._stream.encode())
            self._container.close()
            make_readable(self._tmp)
        except BaseException:
            self.discard()
            raise
        os.replace(self._tmp, self.out)
        return self.out

    def discard(self) -> None:
        with contextlib.suppress(Exception):
            self._container.close()
        self._tmp.unlink(missing_ok=True)


def write_mp4(frames: Iterable[dict[str, np.ndarray] | np.ndarray], out: str | Path, fps: float = 1 / DT,
              codec: str = "h264") -> Path:
    """Stream RGB frames into an mp4: each frame one HxWx3 image, or a dict of camera images put side by side.

    Every image is resized to the first one's size. Frames are consumed one at a time, so a long rollout
    never sits in memory. On any failure no half-written video is left behind. For watching: the encoder
    spaces the key frames (VideoWriter's `seekable`).
    """
    out = Path(out)
    writer = VideoWriter(out, fps, codec, seekable=False)
    try:
        for frame in frames:
            images = list(frame.values()) if isinstance(frame, Mapping) else [frame]
            if writer.frames == 0:
                h, w = images[0].shape[:2]
                n = len(images)
            if len(images) != n:
                raise EpisodeError(f"{out}: a frame has {counted(len(images), 'image')}, the first had {n}")
            writer.write(np.hstack([img if img.shape[:2] == (h, w) else cv2.resize(img, (w, h)) for img in images]))
    except BaseException:
        writer.discard()
        raise
    return writer.close()


def write_video(path: str | Path, out: str | Path | None = None, fps: float = 1 / DT,
                codec: str = "h264") -> tuple[Path, Path]:
    """An mp4 of the episode's cameras side by side and a png of its actions; returns both paths."""
    path = Path(path)
    out = Path(out) if out is not None else path.with_suffix(".mp4")
    plot = out.with_name(f"{out.stem}_actions.png")
    with Episode(path) as ep:
        write_mp4((ep.images(t) for t in range(len(ep))), out, fps, codec)
        _plot_actions(ep, plot)
    return out, plot


# The LeRobot commands this CLI had: lerobot_format.py, which imports this module, has them now, so that neither
# module needs the other. Not subcommands (the help lists what this CLI does), only a clearer error than
# argparse's "invalid choice" for the scripts and habits that still say them.
MOVED_COMMANDS = {"export-lerobot": "python lerobot_format.py export DIR OUT",
                  "import-lerobot": "python lerobot_format.py import ROOT OUT"}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Inspect, validate and visualize ALOHA HDF5 episodes.")
    commands = parser.add_subparsers(dest="command", required=True)
    info = commands.add_parser("info", help="episode count, lengths, cameras, action ranges and a digest of the "
                                            "data, per folder")
    info.add_argument("dirs", nargs="+", metavar="DIR", help="episode folders")
    check = commands.add_parser("check", help="validate every episode file; exit 1 if any is bad")
    check.add_argument("dirs", nargs="+", metavar="DIR", help="episode folders")
    video = commands.add_parser("video", help="mp4 of the cameras side by side, png of the actions")
    video.add_argument("file", metavar="FILE", help="an episode file")
    video.add_argument("--out", help="mp4 path (default: next to FILE); the png goes beside it")
    video.add_argument("--fps", type=float, default=1 / DT, help="frames per second (default: %(default)s)")
    video.add_argument("--codec", choices=tuple(VIDEO_CODECS), default="h264",
                       help="H.264 plays in every browser; AV1 is smaller (default: %(default)s)")
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in MOVED_COMMANDS:
        parser.error(f"{argv[0]} has moved: use `{MOVED_COMMANDS[argv[0]]}`")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            _info(args.dirs)
        elif args.command == "check":
            return _check(args.dirs)
        else:
            mp4, png = write_video(args.file, args.out, args.fps, args.codec)
            print(f"wrote {mp4} and {png}")
    except (EpisodeError, OSError) as e:
        print(f"error: {_reason(e)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
