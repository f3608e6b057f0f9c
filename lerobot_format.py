"""LeRobotDataset v3.0, where most robot-learning users keep their demonstrations: export and import.

    python lerobot_format.py export DIR OUT [--fps 50] [--task TEXT] [--codec h264|av1]
    python lerobot_format.py import ROOT OUT [--image-codec jpeg|png]

A v3.0 dataset is a folder of a few large files, not one file per episode (lerobot >= 0.4 reads no other):

    meta/info.json                 version, fps, totals, path templates, every feature's dtype, shape, names
    meta/stats.json                min, max, mean, std (population), count, q01..q99 per feature
    meta/tasks.parquet             the task strings (pandas index "task") and their task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: where its rows and video frames are
    data/chunk-CCC/file-FFF.parquet            one row per frame, many episodes per file
    videos/observation.images.<cam>/chunk-CCC/file-FFF.mp4   many episodes per file, frame i at i / fps

The mapping: observation.state <- qpos, observation.velocity <- qvel, observation.effort <- effort, action =
the 14 arm targets and the 2 base velocities (16-D), observation.images.<cam> <- each camera. Every export is
robot_type "mobile_aloha", a static episode too: one robot, whose base's motion (or its zeros) is in the
action, so lerobot's merge, which wants one robot_type, combines static and mobile exports.

Each episode's ALOHA attrs (sim flag, task name, scene seed, parking bounds) go as JSON in a declared string
feature, "aloha.attrs", the same on every frame of the episode: lerobot's policies take no input from it (it is
neither observation.* nor action), and its dataset edits keep it, delete and split included, which rebuild the
episodes metadata but keep every declared data column. The import restores them, and reads too the episodes
column "aloha/attrs" where exports before this one kept them. The seeds are what keeps evaluation off the
training scenes. docs/lerobot.md has the whole mapping and the lerobot versions it was checked against.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from episodes import (
    ACTION_DIM,
    ACTION_NAMES,
    DT,
    IMAGE_CODECS,
    STATE_DIM,
    STATE_NAMES,
    VIDEO_CODECS,
    Episode,
    EpisodeError,
    EpisodeWriter,
    VideoWriter,
    _reason,
    counted,
    find_episodes,
    make_readable,
)

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000                 # files per chunk folder
DATA_FILE_MB, VIDEO_FILE_MB = 100, 200  # a new data or video file is started past this size
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
TOLERANCE_S = 1e-4                 # how far a decoded frame's time may be from its timestamp (lerobot's default)
ATTRS_FEATURE = "aloha.attrs"      # the episode's ALOHA HDF5 attrs as JSON, a string feature on every frame
ATTRS_COLUMN = "aloha/attrs"       # where exports before ATTRS_FEATURE kept them: a column of the episodes metadata
ROBOT_TYPE = "mobile_aloha"        # every export's, static or mobile: one robot, its base's motion is in the data
VECTORS = {"observation.state": ("qpos", STATE_NAMES), "observation.velocity": ("qvel", STATE_NAMES),
           "observation.effort": ("effort", STATE_NAMES), "action": ("action", ACTION_NAMES)}
INDICES = ("frame_index", "episode_index", "index", "task_index")

def convert_v21_hint(root: Path) -> str:
    """How lerobot converts the v2.1 dataset at root to v3.0 in place (keeping the original as <name>_old).

    The converter moved in lerobot 0.5.1 from lerobot.datasets.v30 to lerobot.scripts, and lerobot 0.4 takes
    --root as the folder that holds the dataset (<root>/<repo-id>), 0.5 and later as the dataset itself. Without
    --push-to-hub=false it uploads the result to the hub.
    """
    module = "convert_dataset_v21_to_v30 --repo-id={id} --root={root} --push-to-hub=false"
    root = root.absolute()  # "." has no name to give as the repo id
    return (f"lerobot >= 0.5.1: python -m lerobot.scripts.{module.format(id=root.name, root=root)}; lerobot 0.4: "
            f"python -m lerobot.datasets.v30.{module.format(id=root.name, root=root.parent)}; lerobot 0.5.0: that "
            f"module with --root={root}")


def _pa():
    """pyarrow, imported here so that `import episodes` and training stay light."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    return pa, pq


def image_key(cam: str) -> str:
    return f"observation.images.{cam}"


# ----------------------------------------------------------------------------------------------------------------
# Statistics as meta/stats.json holds them

def vector_stats(x: np.ndarray) -> dict[str, list]:
    """Per-dimension stats of (N, D) frames; std is the population std, as lerobot's."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0)}
    out.update({f"q{round(q * 100):02d}": np.quantile(x, q, axis=0) for q in QUANTILES})
    return {**{k: v.tolist() for k, v in out.items()}, "count": [len(x)]}


class ImageStats:
    """Per-channel stats of uint8 frames in [0, 1], exact: a 256-bin histogram per channel holds them all."""

    def __init__(self):
        self.hist, self.frames = np.zeros((3, 256), np.int64), 0

    def add(self, img: np.ndarray) -> None:
        for c in range(3):
            self.hist[c] += np.bincount(img[..., c].ravel(), minlength=256)
        self.frames += 1

    def merge(self, other: ImageStats) -> None:
        self.hist += other.hist
        self.frames += other.frames

    def result(self) -> dict[str, list]:
        v = np.arange(256) / 255.0
        n = self.hist.sum(1)
        mean = self.hist @ v / n
        std = np.sqrt(np.maximum(self.hist @ v ** 2 / n - mean ** 2, 0.0))
        cdf = np.cumsum(self.hist, 1) / n[:, None]
        seen = [np.flatnonzero(h) for h in self.hist]
        out = {"min": [v[i[0]] for i in seen], "max": [v[i[-1]] for i in seen], "mean": mean, "std": std}
        out.update({f"q{round(q * 100):02d}": [v[np.searchsorted(c, q)] for c in cdf] for q in QUANTILES})
        return {**{k: np.reshape(s, (3, 1, 1)).tolist() for k, s in out.items()}, "count": [self.frames]}


# ----------------------------------------------------------------------------------------------------------------
# Export

def _task_text(attrs: dict, task: str | None) -> str:
    """The episode's instruction: the one given, else the sim task's description, else its recorded name."""
    if task:
        return task
    name = str(attrs.get("task", "")) or "unnamed task"
    if attrs.get("sim"):
        with contextlib.suppress(ImportError):
            from sim_env import TASKS
            if name in TASKS:
                return TASKS[name].description
    return name


def _json_attrs(attrs: dict) -> str:
    def plain(v):
        return v.tolist() if isinstance(v, np.ndarray) else v.item() if isinstance(v, np.generic) else v
    return json.dumps({k: plain(v) for k, v in attrs.items()}, sort_keys=True)


def _fixed_list(pa, values: np.ndarray):
    values = np.ascontiguousarray(values, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), values.shape[1])


def _write_parquet(path: Path, table) -> None:
    _, pq = _pa()
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


def _tasks_table(pa, tasks: list[str]):
    """The task strings as a pandas index named "task" (what lerobot's pd.read_parquet expects), written with
    pyarrow alone: the pandas metadata says which column is the index."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    meta = {"index_columns": ["task"], "column_indexes": [],
            "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                         "numpy_type": "int64", "metadata": None},
                        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                         "metadata": None}],
            "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    return table.replace_schema_metadata({b"pandas": json.dumps(meta).encode()})


def export_lerobot(src: str | Path, out: str | Path, fps: int = round(1 / DT), task: str | None = None,
                   codec: str = "h264") -> dict:
    """Write the episodes under src as a LeRobotDataset v3.0 in out (which must not exist yet).

    Everything is written into a temporary folder beside out and renamed at the end, so out is either the
    whole dataset or absent. Partial episodes (cut short by a fault) are skipped. Returns a summary.
    """
    pa, _ = _pa()
    out = Path(out)
    if out.exists():
        raise EpisodeError(f"{out}: already exists; export writes a new dataset folder")
    if codec not in VIDEO_CODECS:
        raise EpisodeError(f"{out}: unknown codec {codec!r}: expected one of {', '.join(VIDEO_CODECS)}")
    if fps < 1:
        raise EpisodeError(f"{out}: fps must be a positive integer, got {fps}")
    start = time.perf_counter()
    paths, skipped = [], []
    for path in find_episodes(src):
        with Episode(path) as ep:
            (skipped if ep.attrs.get("partial") else paths).append(path)
    if not paths:
        raise EpisodeError(f"{src}: every episode is partial; nothing to export")
    with Episode(paths[0]) as ep:
        cameras, shape, sim = ep.camera_names, ep.image_shape, ep.sim
    if shape[0] % 2 or shape[1] % 2:
        raise EpisodeError(f"{paths[0]}: images are {shape[0]}x{shape[1]}; LeRobot's videos (yuv420p) hold even "
                           "sizes only")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    writers: dict[str, VideoWriter] = {}
    try:
        tasks: list[str] = []
        episodes, frames_all = [], {key: [] for key in VECTORS}
        scalars_all = {key: [] for key in ("timestamp", *INDICES)}
        image_totals = {cam: ImageStats() for cam in cameras}
        data_rows = []
        files = {"data": 0, **dict.fromkeys(cameras, 0)}  # how many files each stream has finished
        video_start = dict.fromkeys(cameras, 0)  # frames already in each camera's current file
        index = 0

        def flush_data() -> None:
            if data_rows:
                table = pa.concat_tables(data_rows)
                c, f = divmod(files["data"], CHUNKS_SIZE)
                _write_parquet(tmp / DATA_PATH.format(chunk_index=c, file_index=f), table)
                data_rows.clear()
                files["data"] += 1

        for e, path in enumerate(paths):
            with Episode(path, cameras) as ep:
                if ep.image_shape != shape:
                    raise EpisodeError(f"{path}: images are {ep.image_shape}, the first episode's {shape}; "
                                       "one dataset has one image shape per camera")
                T, attrs = len(ep), ep.attrs
                text = _task_text(attrs, task)
                if text not in tasks:
                    tasks.append(text)
                arrays = {key: getattr(ep, attr) for key, (attr, _) in VECTORS.items()}
                row = {"episode_index": e, "tasks": [text], "length": T}
                if data_rows and sum(t.nbytes for t in data_rows) > DATA_FILE_MB * 2 ** 20:
                    flush_data()
                row["data/chunk_index"], row["data/file_index"] = divmod(files["data"], CHUNKS_SIZE)
                row["dataset_from_index"], row["dataset_to_index"] = index, index + T
                frame = np.arange(T)
                columns = {key: _fixed_list(pa, arrays[key]) for key in VECTORS}
                columns["timestamp"] = pa.array((frame / fps).astype(np.float32))
                columns.update({"frame_index": pa.array(frame, pa.int64()),
                                "episode_index": pa.array(np.full(T, e), pa.int64()),
                                "index": pa.array(index + frame, pa.int64()),
                                "task_index": pa.array(np.full(T, tasks.index(text)), pa.int64()),
                                ATTRS_FEATURE: pa.array([_json_attrs(attrs)] * T, pa.string())})
                data_rows.append(pa.table(columns))
                stats = {key: vector_stats(arrays[key]) for key in VECTORS}
                stats.update({key: vector_stats(columns[key].to_numpy()[:, None]) for key in ("timestamp", *INDICES)})
                for key in VECTORS:
                    frames_all[key].append(arrays[key])
                for key in ("timestamp", *INDICES):
                    scalars_all[key].append(columns[key].to_numpy())
                for cam in cameras:
                    key = image_key(cam)
                    if cam in writers and writers[cam].bytes > VIDEO_FILE_MB * 2 ** 20:
                        writers.pop(cam).close()
                        files[cam] += 1
                        video_start[cam] = 0
                    c, f = divmod(files[cam], CHUNKS_SIZE)
                    if cam not in writers:
                        target = tmp / VIDEO_PATH.format(video_key=key, chunk_index=c, file_index=f)
                        target.parent.mkdir(parents=True, exist_ok=True)
                        writers[cam] = VideoWriter(target, fps, codec)
                    episode_stats = ImageStats()
                    for t in range(T):
                        img = ep.image(cam, t)
                        writers[cam].write(img)
                        episode_stats.add(img)
                    image_totals[cam].merge(episode_stats)
                    stats[key] = episode_stats.result()
                    row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"] = c, f
                    row[f"videos/{key}/from_timestamp"] = video_start[cam] / fps
                    row[f"videos/{key}/to_timestamp"] = (video_start[cam] + T) / fps
                    video_start[cam] += T
                for key, s in stats.items():
                    for name, value in s.items():
                        row[f"stats/{key}/{name}"] = value
                row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
                episodes.append(row)
                index += T
        flush_data()
        for cam in list(writers):
            writers.pop(cam).close()

        features = {key: {"dtype": "float32", "shape": [len(names)], "names": list(names)}
                    for key, (_, names) in VECTORS.items()}
        h, w = shape[:2]
        for cam in cameras:
            features[image_key(cam)] = {
                "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                "info": {"video.height": h, "video.width": w, "video.codec": codec, "video.pix_fmt": "yuv420p",
                         "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}}
        features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
        features.update({key: {"dtype": "int64", "shape": [1], "names": None} for key in INDICES})
        features[ATTRS_FEATURE] = {"dtype": "string", "shape": [1], "names": None}
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
                "total_episodes": len(episodes), "total_frames": index, "total_tasks": len(tasks),
                "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB,
                "video_files_size_in_mb": VIDEO_FILE_MB, "fps": fps, "splits": {"train": f"0:{len(episodes)}"},
                "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": features}
        stats = {key: vector_stats(np.concatenate(frames_all[key])) for key in VECTORS}
        stats.update({key: vector_stats(np.concatenate(v)[:, None]) for key, v in scalars_all.items()})
        stats.update({image_key(cam): image_totals[cam].result() for cam in cameras})
        (tmp / "meta").mkdir(exist_ok=True)
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4) + "\n")
        (tmp / "meta/stats.json").write_text(json.dumps(stats, indent=4) + "\n")
        _write_parquet(tmp / "meta/tasks.parquet", _tasks_table(pa, tasks))
        _write_parquet(tmp / EPISODES_PATH, pa.Table.from_pylist(episodes))
        make_readable(tmp)
        os.rename(tmp, out)
    except BaseException:
        for writer in writers.values():
            writer.discard()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"episodes": len(episodes), "frames": index, "skipped": [str(p) for p in skipped], "cameras": cameras,
            "sim": sim, "seconds": time.perf_counter() - start}


# ----------------------------------------------------------------------------------------------------------------
# Import

def _load_info(root: Path) -> dict:
    path = root / "meta/info.json"
    if not path.is_file():
        if (root / "meta/episodes.jsonl").exists() or (root / "meta/tasks.jsonl").exists():
            raise EpisodeError(f"{root}: a LeRobot v2.x dataset (meta/episodes.jsonl) without meta/info.json")
        raise EpisodeError(f"{path}: missing; {root} is not a LeRobot dataset")
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise EpisodeError(f"{path}: not readable JSON ({e})") from None
    version = str(info.get("codebase_version", ""))
    if not version:
        raise EpisodeError(f"{path}: no codebase_version; expected {CODEBASE_VERSION}")
    if version.startswith("v2") or version.startswith("v1"):
        raise EpisodeError(f"{path}: codebase_version {version}: this reads LeRobotDataset v3.0 only. Convert it "
                           f"with lerobot ({convert_v21_hint(root)}); lerobot converts v2.1, so convert older "
                           "versions to v2.1 first")
    if not version.startswith("v3"):
        raise EpisodeError(f"{path}: codebase_version {version}: expected {CODEBASE_VERSION}")
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise EpisodeError(f"{path}: no {key!r}")
    return info


def _check_feature(info_path: Path, features: dict, key: str, shapes: Sequence[list[int]], what: str) -> None:
    ft = features[key]
    if list(ft.get("shape", [])) not in [list(s) for s in shapes]:
        expected = " or ".join(str(list(s)) for s in shapes)
        raise EpisodeError(f"{info_path}: feature {key!r} has shape {ft.get('shape')}; expected {expected} "
                           f"({what})")


def _cameras(info_path: Path, features: dict) -> dict[str, dict]:
    """camera name -> its feature, for the video or image features named observation.images.<cam>."""
    cams = {}
    for key, ft in features.items():
        if key.startswith("observation.images.") and ft.get("dtype") in ("video", "image"):
            shape = list(ft.get("shape", []))
            if len(shape) != 3 or shape[2] != 3:
                raise EpisodeError(f"{info_path}: feature {key!r} has shape {shape}; expected [height, width, 3]")
            cams[key.removeprefix("observation.images.")] = ft
    if not cams:
        raise EpisodeError(f"{info_path}: no camera features (observation.images.<cam> of dtype video or image)")
    return cams


class _VideoReader:
    """One camera's frames, file by file. Decoding goes forwards, as a file's episodes are stored; an episode
    that starts at or before the last frame read seeks back (to the keyframe before it) instead."""

    def __init__(self, root: Path, template: str, key: str):
        self.root, self.template, self.key = root, template, key
        self.path = self.container = self.frames = self.last = None

    def _open(self, path: Path, start: float) -> None:
        import av

        self.close()
        try:
            self.container = av.open(str(path))
            stream = self.container.streams.video[0]
            if start > 0:
                self.container.seek(int(start / stream.time_base), stream=stream, backward=True)
            self.frames = self.container.decode(stream)
        except (av.error.FFmpegError, OSError) as e:
            raise EpisodeError(f"{path}: cannot decode this video: {e}") from None
        self.path = path

    def read(self, chunk: int, file: int, times: np.ndarray) -> Iterator[np.ndarray]:
        """The frames stamped at `times` (s, increasing), each within TOLERANCE_S of its time."""
        import av

        path = self.root / self.template.format(video_key=self.key, chunk_index=chunk, file_index=file)
        if not path.is_file():
            raise EpisodeError(f"{path}: missing (the video of {self.key}, chunk {chunk}, file {file})")
        if path != self.path or self.last is None or times[0] <= self.last + TOLERANCE_S:
            self._open(path, float(times[0]))
        for i, t in enumerate(times):
            if i and t <= times[i - 1]:
                raise EpisodeError(f"{path}: frame times must increase within an episode ({t} after {times[i - 1]})")
            try:
                frame = next((f for f in self.frames if f.time is not None and f.time >= t - TOLERANCE_S), None)
            except av.error.FFmpegError as e:
                raise EpisodeError(f"{path}: cannot decode this video near {t:.4f} s: {e}") from None
            if frame is None:
                raise EpisodeError(f"{path}: no frame at {t:.4f} s (the video ends before the episode does)")
            if abs(frame.time - t) > TOLERANCE_S:
                raise EpisodeError(f"{path}: the frame for {t:.4f} s is stamped {frame.time:.4f} s "
                                   f"(tolerance {TOLERANCE_S} s)")
            self.last = frame.time
            yield frame.to_ndarray(format="rgb24")

    def close(self) -> None:
        if self.container is not None:
            self.container.close()
        self.path = self.container = self.frames = self.last = None


def _decode_image(value, where: str) -> np.ndarray:
    data = value.get("bytes") if isinstance(value, dict) else None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
    if img is None:
        raise EpisodeError(f"{where}: not a decodable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _parse_attrs(text: str | None, where: str) -> dict:
    """An episode's ALOHA attrs from their JSON; none ({}) where a dataset (not ours) has none."""
    if not text:
        return {}
    try:
        attrs = json.loads(text)
    except ValueError as e:
        raise EpisodeError(f"{where}: not readable JSON ({e})") from None
    if not isinstance(attrs, dict):
        raise EpisodeError(f"{where}: a JSON {type(attrs).__name__}, not an object of attrs")
    return attrs


def import_lerobot(root: str | Path, out: str | Path, image_codec: str = "jpeg") -> dict:
    """Write a LeRobotDataset v3.0 as ALOHA HDF5 episodes (episode_0.hdf5 ...) in out, which must not exist.

    Actions of 14 dimensions (no base) get zero base velocities. Written into a temporary folder and renamed
    at the end: out is the whole import or absent. Returns a summary.
    """
    pa, pq = _pa()
    import pyarrow.compute as pc
    root, out = Path(root), Path(out)
    if out.exists():
        raise EpisodeError(f"{out}: already exists; import writes a new folder of episodes")
    start = time.perf_counter()
    info = _load_info(root)
    info_path, features, fps = root / "meta/info.json", info["features"], float(info["fps"])
    for key in ("observation.state", "action"):
        if key not in features:
            raise EpisodeError(f"{info_path}: no feature {key!r} (needed for ALOHA's qpos and action)")
    _check_feature(info_path, features, "observation.state", [[STATE_DIM]], "the 14 ALOHA joints, left arm first")
    _check_feature(info_path, features, "action", [[STATE_DIM], [ACTION_DIM]],
                   "14 arm targets, optionally followed by 2 base velocities")
    for key in ("observation.velocity", "observation.effort"):
        if key in features:
            _check_feature(info_path, features, key, [[STATE_DIM]], "one value per ALOHA joint")
    cameras = _cameras(info_path, features)
    episode_files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    data_files = sorted((root / "data").glob("*/*.parquet"))
    if not episode_files:
        raise EpisodeError(f"{root / 'meta/episodes'}: no episode metadata (chunk-XXX/file-XXX.parquet)")
    if not data_files:
        raise EpisodeError(f"{root / 'data'}: no data files (chunk-XXX/file-XXX.parquet)")
    tables = []
    for f in episode_files:
        t = pq.read_table(f)
        for column in ("episode_index", "dataset_from_index", "dataset_to_index"):
            if column not in t.column_names:
                raise EpisodeError(f"{f}: no column {column!r}")
        tables.append(t.drop_columns([c for c in t.column_names if c.startswith("stats/")]))
    episodes = pa.concat_tables(tables, promote_options="default").to_pylist()
    episodes.sort(key=lambda r: int(r["episode_index"]))
    data = []
    for f in data_files:
        table = pq.read_table(f)
        for key in ("observation.state", "action", "index", "timestamp",
                    *(k for k in ("observation.velocity", "observation.effort") if k in features),
                    *(image_key(c) for c, ft in cameras.items() if ft["dtype"] == "image")):
            if key not in table.column_names:
                raise EpisodeError(f"{f}: no column {key!r}, which meta/info.json declares")
        for key in (k for k in VECTORS if k in table.column_names and k in features):
            typ, n = table.schema.field(key).type, features[key]["shape"][0]
            if not (pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ)):
                raise EpisodeError(f"{f}: column {key!r} is {typ}; expected a list of {n} floats a row")
            widths = set(pc.list_value_length(table.column(key)).to_pylist())
            if widths - {n}:
                raise EpisodeError(f"{f}: column {key!r} holds {sorted(widths)} values a row; meta/info.json "
                                   f"says {n}")
        data.append(table)
    table = pa.concat_tables(data, promote_options="default")
    index = np.asarray(table.column("index"))
    order = np.argsort(index, kind="stable")
    position = {int(i): p for p, i in enumerate(index[order])}
    index_sorted, episode_sorted = index[order], np.asarray(table.column("episode_index"))[order]
    vec = {key: np.asarray(table.column(key).combine_chunks().flatten()).reshape(len(table), -1)[order]
           for key in VECTORS if key in table.column_names}
    timestamps = np.asarray(table.column("timestamp"))[order]
    frame_attrs = table.column(ATTRS_FEATURE) if ATTRS_FEATURE in table.column_names else None
    image_columns = {c: table.column(image_key(c)) for c, ft in cameras.items() if ft["dtype"] == "image"}
    readers = {c: _VideoReader(root, info.get("video_path") or "", image_key(c))
               for c, ft in cameras.items() if ft["dtype"] == "video"}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    frames = 0
    try:
        for row in episodes:
            e, lo, hi = int(row["episode_index"]), int(row["dataset_from_index"]), int(row["dataset_to_index"])
            if lo not in position or hi - 1 not in position:
                raise EpisodeError(f"{episode_files[0].parent.parent}: episode {e}'s rows {lo}..{hi - 1} are not "
                                   f"all in {root / 'data'}")
            rows = np.arange(position[lo], position[hi - 1] + 1)
            if not np.array_equal(index_sorted[rows], np.arange(lo, hi)) or np.any(episode_sorted[rows] != e):
                raise EpisodeError(f"{root / 'data'}: the rows with index {lo}..{hi - 1} are not exactly "
                                   f"episode {e}'s frames (missing, repeated or another episode's)")
            T = len(rows)
            qpos = vec["observation.state"][rows]
            zeros = np.zeros((T, STATE_DIM), np.float32)
            qvel = vec["observation.velocity"][rows] if "observation.velocity" in vec else zeros
            effort = vec["observation.effort"][rows] if "observation.effort" in vec else zeros
            action = vec["action"][rows]
            if action.shape[1] == STATE_DIM:
                action = np.concatenate([action, np.zeros((T, ACTION_DIM - STATE_DIM), np.float32)], axis=1)
            streams = {}
            for cam, reader in readers.items():
                key = image_key(cam)
                missing = [c for c in (f"videos/{key}/chunk_index", f"videos/{key}/file_index",
                                       f"videos/{key}/from_timestamp") if c not in row]
                if missing:
                    raise EpisodeError(f"{episode_files[0]}: no column {missing[0]!r} for camera {cam}")
                times = row[f"videos/{key}/from_timestamp"] + timestamps[rows].astype(np.float64)
                streams[cam] = reader.read(int(row[f"videos/{key}/chunk_index"]),
                                           int(row[f"videos/{key}/file_index"]), times)
            if frame_attrs is not None and frame_attrs[int(order[rows[0]])].is_valid:
                attrs = _parse_attrs(frame_attrs[int(order[rows[0]])].as_py(),
                                     f"{root / 'data'}: {ATTRS_FEATURE} of row {lo}")
            else:
                attrs = _parse_attrs(row.get(ATTRS_COLUMN), f"{episode_files[0].parent.parent}: {ATTRS_COLUMN} of "
                                                            f"episode {e}")
            sim = bool(attrs.pop("sim", False))
            for key in ("compress", "image_codec"):
                attrs.pop(key, None)
            attrs.setdefault("task", (row.get("tasks") or [""])[0])
            attrs["lerobot_episode_index"] = e
            with EpisodeWriter(tmp, list(cameras), image_codec=image_codec, sim=sim, attrs=attrs) as writer:
                for t in range(T):
                    images = {cam: next(stream) for cam, stream in streams.items()}
                    for cam, column in image_columns.items():
                        images[cam] = _decode_image(column[int(order[rows[t]])].as_py(),
                                                    f"{root / 'data'}: {image_key(cam)} of row {lo + t}")
                    for cam, img in images.items():
                        h, w = cameras[cam]["shape"][:2]
                        if img.shape[0] < h or img.shape[1] < w:
                            raise EpisodeError(f"{info_path}: {image_key(cam)} is declared {h}x{w}, its frames "
                                               f"are {img.shape[0]}x{img.shape[1]}")
                        images[cam] = img[:h, :w]  # an encoder pads odd sizes to even ones
                    writer.add({"qpos": qpos[t], "qvel": qvel[t], "effort": effort[t], "images": images}, action[t])
            frames += T
        make_readable(tmp)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        for reader in readers.values():
            reader.close()
    return {"episodes": len(episodes), "frames": frames, "cameras": list(cameras), "fps": fps,
            "seconds": time.perf_counter() - start}


# ----------------------------------------------------------------------------------------------------------------
# Command line

def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="ALOHA HDF5 episodes as a LeRobotDataset v3.0, and back.")
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="write the episodes of DIR as a LeRobotDataset v3.0")
    export.add_argument("dir", metavar="DIR", help="folder of ALOHA HDF5 episodes")
    export.add_argument("out", metavar="OUT", help="the dataset folder to create (must not exist)")
    export.add_argument("--fps", type=int, default=round(1 / DT), help="frames per second (default: %(default)s)")
    export.add_argument("--task", help="the task instruction of every episode (default: the sim task's "
                                       "description, or the task name recorded in each episode)")
    export.add_argument("--codec", choices=tuple(VIDEO_CODECS), default="h264",
                        help="video codec; lerobot reads both (default: %(default)s)")
    imp = commands.add_parser("import", help="write a LeRobotDataset v3.0 as ALOHA HDF5 episodes")
    imp.add_argument("root", metavar="ROOT", help="the dataset folder (meta/info.json inside)")
    imp.add_argument("out", metavar="OUT", help="the episode folder to create (must not exist)")
    imp.add_argument("--image-codec", choices=tuple(IMAGE_CODECS), default="jpeg",
                     help="how the frames are stored: jpeg, as ALOHA records, or png, lossless and larger "
                          "(default: %(default)s)")
    args = parser.parse_args(argv)
    try:
        if args.command == "export":
            done = export_lerobot(args.dir, args.out, fps=args.fps, task=args.task, codec=args.codec)
            skipped = f", skipped {len(done['skipped'])} partial" if done["skipped"] else ""
        else:
            done = import_lerobot(args.root, args.out, image_codec=args.image_codec)
            skipped = ""
    except (EpisodeError, OSError) as e:
        print(f"error: {_reason(e)}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}: {counted(done['episodes'], 'episode')}, {counted(done['frames'], 'frame')}, "
          f"{'camera' if len(done['cameras']) == 1 else 'cameras'} {', '.join(done['cameras'])}{skipped} "
          f"({done['seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
