"""LeRobotDataset v3.0 export and import. The format is checked by reading the files with pyarrow and PyAV
directly, never with lerobot_format's own readers, so an exporter and importer that agree on a wrong layout
still fail here."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import av
import cv2
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from episodes import ACTION_NAMES, STATE_NAMES, Episode, EpisodeError, EpisodeWriter
from lerobot_format import export_lerobot, import_lerobot

ROOT = Path(__file__).resolve().parents[1]
H, W = 48, 64
CAMS = ("cam_high", "cam_left_wrist")
LENGTHS = (12, 20, 7)


def scene(t: int, k: int, e: int) -> np.ndarray:
    """A smooth, moving image (what a video codec keeps well): gradients plus a bright square; blue says which
    frame it is, 9 levels a step."""
    y, x = np.mgrid[:H, :W]
    img = np.stack([x * 3 + 40 * k, y * 4 + 10 * e, np.full_like(x, 40 + 9 * t)], -1)
    img[10:22, 5 + 2 * t:17 + 2 * t] = 230
    return img.astype(np.uint8)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("hdf5")
    rng = np.random.default_rng(0)
    for e, T in enumerate(LENGTHS):
        attrs = {"task": "open_drawer", "seed": 40 + e, "layout": "mobile", "park_error": [0.02, 0.04, 0.06]}
        with EpisodeWriter(folder, CAMS, image_codec="png", attrs=attrs) as w:
            for t in range(T):
                obs = {k: rng.normal(size=14).astype(np.float32) for k in ("qpos", "qvel", "effort")}
                obs["images"] = {cam: scene(t, k, e) for k, cam in enumerate(CAMS)}
                w.add(obs, rng.normal(size=16))
    with EpisodeWriter(folder, CAMS, image_codec="png", attrs={"task": "open_drawer", "partial": True}) as w:
        w.add({"qpos": np.zeros(14), "qvel": np.zeros(14), "effort": np.zeros(14),
               "images": {cam: scene(0, 0, 0) for cam in CAMS}}, np.zeros(16))
    return folder


@pytest.fixture(scope="module")
def dataset(source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "ds"
    done = export_lerobot(source, out, fps=50, task="open the drawer")
    assert done["episodes"] == 3 and len(done["skipped"]) == 1  # the partial episode stays out
    return out


def test_info_declares_what_the_parquet_files_hold(dataset):
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50 and isinstance(info["fps"], int)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, sum(LENGTHS), 1)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert info["splits"] == {"train": "0:3"} and info["chunks_size"] == 1000
    features = info["features"]
    assert all({"dtype", "shape", "names"} <= ft.keys() for ft in features.values())
    assert features["observation.state"]["names"] == list(STATE_NAMES)
    assert features["action"] == {"dtype": "float32", "shape": [16], "names": list(ACTION_NAMES)}
    for cam in CAMS:
        ft = features[f"observation.images.{cam}"]
        assert ft["dtype"] == "video" and ft["shape"] == [H, W, 3] and ft["names"] == ["height", "width", "channels"]
        assert ft["info"]["video.fps"] == 50 and ft["info"]["video.pix_fmt"] == "yuv420p"
    files = sorted((dataset / "data").glob("chunk-*/file-*.parquet"))
    schema = pq.read_schema(files[0])
    assert set(schema.names) == {k for k, ft in features.items() if ft["dtype"] != "video"}
    for key in schema.names:
        ft, typ = features[key], schema.field(key).type
        if ft["dtype"] == "string":
            assert typ == pa.string() and ft["shape"] == [1], key
        elif ft["shape"] == [1]:  # a plain scalar column, not a list of one
            assert typ == pa.from_numpy_dtype(np.dtype(ft["dtype"])), key
        else:
            assert pa.types.is_fixed_size_list(typ) and typ.list_size == ft["shape"][0], key
            assert typ.value_type == pa.float32(), key


def test_rows_are_globally_indexed_and_each_episode_names_its_own_range(dataset):
    data = pa.concat_tables([pq.read_table(f) for f in sorted((dataset / "data").glob("*/*.parquet"))])
    index, episode = data.column("index").to_numpy(), data.column("episode_index").to_numpy()
    np.testing.assert_array_equal(index, np.arange(sum(LENGTHS)))
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["episode_index"] for r in episodes] == [0, 1, 2]
    start = 0
    for row, T in zip(episodes, LENGTHS, strict=True):
        assert (row["dataset_from_index"], row["dataset_to_index"], row["length"]) == (start, start + T, T)
        assert row["tasks"] == ["open the drawer"]
        rows = slice(start, start + T)
        assert np.all(episode[rows] == row["episode_index"])
        np.testing.assert_array_equal(data.column("frame_index").to_numpy()[rows], np.arange(T))
        np.testing.assert_allclose(data.column("timestamp").to_numpy()[rows], np.arange(T) / 50, atol=1e-6)
        start += T
    tasks = pq.read_table(dataset / "meta/tasks.parquet")
    assert tasks.schema.pandas_metadata["index_columns"] == ["task"]  # pandas reads the strings as the index
    assert tasks.column("task").to_pylist() == ["open the drawer"] and tasks.column("task_index").to_pylist() == [0]


def test_each_frame_decodes_at_its_timestamp_and_matches_the_source(dataset, source):
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for k, cam in enumerate(CAMS):
        key = f"observation.images.{cam}"
        path = dataset / f"videos/{key}/chunk-000/file-000.mp4"
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            assert stream.codec_context.name == "h264" and stream.codec_context.pix_fmt == "yuv420p"
            decoded = [(f.time, f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
        assert len(decoded) == sum(LENGTHS)
        for e, (row, T) in enumerate(zip(episodes, LENGTHS, strict=True)):
            assert row[f"videos/{key}/chunk_index"] == 0 and row[f"videos/{key}/file_index"] == 0
            start = row[f"videos/{key}/from_timestamp"]
            assert row[f"videos/{key}/to_timestamp"] == pytest.approx(start + T / 50)
            for t in range(T):
                time, img = next((ft, im) for ft, im in decoded if abs(ft - (start + t / 50)) < 1e-4)
                assert np.abs(img.astype(int) - scene(t, k, e)).mean() < 4, (cam, e, t)
                assert abs(img[..., 2].mean() - scene(t, k, e)[..., 2].mean()) < 3, (cam, e, t)  # not a neighbour


def test_stats_have_lerobots_shapes_and_population_std(dataset):
    stats = json.loads((dataset / "meta/stats.json").read_text())
    data = pq.read_table(sorted((dataset / "data").glob("*/*.parquet"))[0])
    names = ("min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99")
    for key, dim in (("observation.state", 14), ("observation.effort", 14), ("action", 16)):
        x = np.stack(data.column(key).to_numpy(zero_copy_only=False))
        assert all(np.shape(stats[key][n]) == (dim,) for n in names) and stats[key]["count"] == [sum(LENGTHS)]
        np.testing.assert_allclose(stats[key]["std"], x.std(0), rtol=1e-5)   # ddof 0
        np.testing.assert_allclose(stats[key]["q50"], np.median(x, 0), rtol=1e-5)
    for key in ("timestamp", "index", "frame_index", "episode_index", "task_index"):
        assert np.shape(stats[key]["mean"]) == (1,)
    for cam in CAMS:
        s = stats[f"observation.images.{cam}"]
        assert all(np.shape(s[n]) == (3, 1, 1) for n in names) and s["count"] == [sum(LENGTHS)]
        assert 0 <= np.min(s["min"]) and np.max(s["max"]) <= 1
    frames = np.stack([scene(t, 0, e) for e, T in enumerate(LENGTHS) for t in range(T)]) / 255.0
    np.testing.assert_allclose(np.ravel(stats["observation.images.cam_high"]["mean"]), frames.mean((0, 1, 2)),
                               rtol=1e-9)
    np.testing.assert_allclose(np.ravel(stats["observation.images.cam_high"]["std"]), frames.std((0, 1, 2)),
                               rtol=1e-6)


def test_a_round_trip_gives_back_the_same_arrays_and_the_attrs_training_needs(dataset, source, tmp_path):
    back = tmp_path / "back"
    done = import_lerobot(dataset, back, image_codec="png")
    assert done["episodes"] == 3
    assert sorted(p.name for p in back.iterdir()) == ["episode_0.hdf5", "episode_1.hdf5", "episode_2.hdf5"]
    for e in range(3):
        with Episode(source / f"episode_{e}.hdf5") as a, Episode(back / f"episode_{e}.hdf5") as b:
            for key in ("qpos", "qvel", "effort", "action"):
                np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
            assert tuple(b.camera_names) == CAMS and b.image_shape == (H, W, 3)
            for t in range(len(a)):
                for cam in CAMS:
                    assert np.abs(a.image(cam, t).astype(int) - b.image(cam, t)).mean() < 4
            # the scene seed keeps evaluation off the training scenes; the task names the checkpoint's task
            assert (b.attrs["seed"], b.attrs["task"], b.sim) == (40 + e, "open_drawer", True)
            np.testing.assert_allclose(b.attrs["park_error"], [0.02, 0.04, 0.06])


def test_training_runs_on_an_imported_copy(dataset, tmp_path):
    import cotrain

    back = tmp_path / "back"
    import_lerobot(dataset, back)
    cfg = cotrain.TrainConfig(mobile=[str(back)], preset="tiny", steps=2, val_every=2, val_batches=1, batch_size=2,
                              workers=0, train_ratio=0.67, out=str(tmp_path / "run"))
    cotrain.train(cfg)
    policy = cotrain.load_policy(tmp_path / "run" / "policy_last.ckpt")
    assert policy.camera_names == CAMS and policy.data_seeds == {40, 41, 42}


def fourteen_d(dataset: Path, out: Path) -> Path:
    """The dataset as the hub's ALOHA sets are: 14-D actions, no base; no velocity feature."""
    shutil.copytree(dataset, out)
    info = json.loads((out / "meta/info.json").read_text())
    info["features"]["action"] = {"dtype": "float32", "shape": [14], "names": {"motors": list(STATE_NAMES)}}
    del info["features"]["observation.velocity"]
    (out / "meta/info.json").write_text(json.dumps(info))
    path = next((out / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    arm = np.stack(table.column("action").to_numpy(zero_copy_only=False))[:, :14].astype(np.float32)
    table = table.drop_columns(["observation.velocity"]).set_column(
        table.schema.get_field_index("action") - 1, "action",
        pa.FixedSizeListArray.from_arrays(pa.array(arm.ravel()), 14))
    pq.write_table(table, path)
    return out


def test_fourteen_d_actions_import_with_zero_base_velocities(dataset, tmp_path):
    hub = fourteen_d(dataset, tmp_path / "hub")
    import_lerobot(hub, tmp_path / "back")
    with Episode(tmp_path / "back/episode_1.hdf5") as ep:
        data = pq.read_table(next((hub / "data").glob("*/*.parquet")))
        arm = np.stack(data.column("action").to_numpy(zero_copy_only=False))[LENGTHS[0]:sum(LENGTHS[:2])]
        np.testing.assert_array_equal(ep.action[:, :14], arm)
        assert not np.any(ep.action[:, 14:]) and not np.any(ep.qvel)


def test_image_features_stored_in_the_parquet_import_too(dataset, tmp_path):
    """Some sets (the hub's *_image ALOHA sims) keep PNG frames in the data files instead of videos."""
    ds = tmp_path / "images"
    shutil.copytree(dataset, ds)
    shutil.rmtree(ds / "videos")
    info = json.loads((ds / "meta/info.json").read_text())
    path = next((ds / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    for k, cam in enumerate(CAMS):
        key = f"observation.images.{cam}"
        info["features"][key] = {"dtype": "image", "shape": [H, W, 3], "names": ["height", "width", "channel"]}
        pngs = [{"bytes": cv2.imencode(".png", cv2.cvtColor(scene(t, k, e), cv2.COLOR_RGB2BGR))[1].tobytes(),
                 "path": None} for e, T in enumerate(LENGTHS) for t in range(T)]
        table = table.append_column(key, pa.array(pngs, pa.struct([("bytes", pa.binary()), ("path", pa.string())])))
    info["video_path"] = None
    (ds / "meta/info.json").write_text(json.dumps(info))
    pq.write_table(table, path)
    import_lerobot(ds, tmp_path / "back", image_codec="png")
    with Episode(tmp_path / "back/episode_2.hdf5") as ep:
        np.testing.assert_array_equal(ep.image("cam_left_wrist", 3), scene(3, 1, 2))  # PNG: exact


def assert_nothing_written(parent: Path, name: str) -> None:
    assert not (parent / name).exists()
    assert not [p for p in parent.iterdir() if p.name.startswith(f".{name}.")], "a temporary folder was left"


def test_bad_datasets_get_errors_naming_the_file_and_field_and_leave_nothing(dataset, tmp_path):
    v21 = tmp_path / "v21"
    (v21 / "meta").mkdir(parents=True)
    (v21 / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1", "fps": 50, "features": {}}))
    (v21 / "meta/episodes.jsonl").write_text('{"episode_index": 0, "tasks": ["x"], "length": 3}\n')
    with pytest.raises(EpisodeError, match=r"info.json: codebase_version v2.1.*convert_dataset_v21_to_v30") as e:
        import_lerobot(v21, tmp_path / "out")
    # lerobot moved the converter in 0.5.1, and 0.4 takes --root as the folder the dataset is in
    assert f"python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=v21 --root={v21} " in str(e.value)
    assert (f"python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=v21 --root={tmp_path} "
            in str(e.value))
    assert str(e.value).count("--push-to-hub=false") == 2  # a local dataset: not uploaded to the hub
    assert_nothing_written(tmp_path, "out")

    no_video = tmp_path / "no_video"
    shutil.copytree(dataset, no_video)
    gone = no_video / "videos/observation.images.cam_left_wrist/chunk-000/file-000.mp4"
    gone.unlink()
    with pytest.raises(EpisodeError, match=f"{gone}: missing"):
        import_lerobot(no_video, tmp_path / "out")
    assert_nothing_written(tmp_path, "out")

    wrong = tmp_path / "wrong"
    shutil.copytree(dataset, wrong)
    info = json.loads((wrong / "meta/info.json").read_text())
    info["features"]["observation.state"]["shape"] = [7]
    (wrong / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(EpisodeError, match=r"info.json: feature 'observation.state' has shape \[7\]; expected \[14\]"):
        import_lerobot(wrong, tmp_path / "out")
    assert_nothing_written(tmp_path, "out")

    with pytest.raises(EpisodeError, match="already exists"):
        export_lerobot(dataset, dataset)


def test_an_export_that_fails_halfway_leaves_nothing(source, tmp_path):
    bad = tmp_path / "src"
    shutil.copytree(source, bad)
    with h5py.File(bad / "episode_2.hdf5", "a") as f:  # another image size than the first episode's
        del f["observations/images/cam_high"]
        f["observations/images/cam_high"] = np.zeros((LENGTHS[2], H // 2, W // 2, 3), np.uint8)
        f.attrs["compress"] = False
        del f["observations/images/cam_left_wrist"]
        f["observations/images/cam_left_wrist"] = np.zeros((LENGTHS[2], H // 2, W // 2, 3), np.uint8)
        del f["compress_len"]
    with pytest.raises(EpisodeError, match="episode_2.hdf5: images are"):
        export_lerobot(bad, tmp_path / "ds")
    assert_nothing_written(tmp_path, "ds")


def test_the_cli_exports_and_imports(source, tmp_path):
    def cli(*args, script="lerobot_format.py"):
        return subprocess.run([sys.executable, script, *map(str, args)], cwd=ROOT, capture_output=True,
                              text=True, timeout=300)

    result = cli("export", source, tmp_path / "ds", "--codec", "av1")
    assert result.returncode == 0, result.stderr
    assert "3 episodes" in result.stdout and "skipped 1 partial" in result.stdout
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["features"]["observation.images.cam_high"]["info"]["video.codec"] == "av1"
    assert info["features"]["observation.images.cam_high"]["dtype"] == "video"
    result = cli("import", tmp_path / "ds", tmp_path / "back", "--image-codec", "png")
    assert result.returncode == 0, result.stderr
    assert len(list((tmp_path / "back").glob("episode_*.hdf5"))) == 3
    with Episode(tmp_path / "back/episode_0.hdf5") as ep:
        assert ep.attrs["image_codec"] == "png"
    result = cli("import", tmp_path / "ds", tmp_path / "back")
    assert result.returncode == 1 and "already exists" in result.stderr and "Traceback" not in result.stderr

    # the episode CLI no longer has them, and its error says where they went
    for old, new in (("export-lerobot", "lerobot_format.py export"), ("import-lerobot", "lerobot_format.py import")):
        result = cli(old, source, tmp_path / "again", script="episodes.py")
        assert result.returncode == 2 and f"{old} has moved: use `python {new}" in result.stderr, result.stderr
        assert not (tmp_path / "again").exists()


def test_a_one_episode_export_says_episode_not_episodes(source, tmp_path, capsys):
    import lerobot_format

    assert lerobot_format.main(["export", str(source / "episode_0.hdf5"), str(tmp_path / "ds")]) == 0
    out = capsys.readouterr().out
    assert f"1 episode, {LENGTHS[0]} frames, cameras {', '.join(CAMS)} (" in out, out
    assert lerobot_format.main(["import", str(tmp_path / "ds"), str(tmp_path / "back")]) == 0
    assert "1 episode, " in capsys.readouterr().out


def test_a_dataset_lerobot_itself_wrote_imports(tmp_path):
    """tests/data/lerobot_v30_made: written by lerobot 0.4.2 (its README says how), AV1 video and PNG images in
    the parquet, 14-D actions, two tasks: the format as lerobot writes it, not as our exporter does."""
    import_lerobot(ROOT / "tests/data/lerobot_v30_made", tmp_path / "back", image_codec="png")
    y, x = np.mgrid[:48, :64]
    for e, T in enumerate((15, 9)):
        with Episode(tmp_path / f"back/episode_{e}.hdf5") as ep:
            assert len(ep) == T and ep.attrs["task"] == f"task {e}" and not ep.sim
            np.testing.assert_allclose(ep.qpos, np.repeat(e + np.arange(T)[:, None] / 100, 14, 1), rtol=1e-6)
            np.testing.assert_allclose(ep.action[:, :14], -ep.qpos, rtol=1e-6)
            assert not np.any(ep.action[:, 14:]) and not np.any(ep.qvel)
            for t in range(T):
                img = np.stack([x * 3, y * 4, np.full_like(x, 40 + 9 * t)], -1)
                assert np.abs(ep.image("cam_high", t).astype(int) - img).mean() < 4, (e, t)
                assert abs(ep.image("cam_high", t)[..., 2].mean() - img[..., 2].mean()) < 3, (e, t)
                np.testing.assert_array_equal(ep.image("cam_low", t), img[::-1])


def test_files_roll_over_between_episodes_and_read_back(source, tmp_path, monkeypatch):
    """Past the size limits a new data or video file starts (with its own timestamps from 0); a writer that
    kept one file, or an importer that read only the first, fails here."""
    import lerobot_format

    monkeypatch.setattr(lerobot_format, "DATA_FILE_MB", 0)
    monkeypatch.setattr(lerobot_format, "VIDEO_FILE_MB", 0)
    export_lerobot(source, tmp_path / "ds")
    episodes = pq.read_table(tmp_path / "ds/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    key = "observation.images.cam_high"
    assert [(r["data/file_index"], r[f"videos/{key}/file_index"]) for r in episodes] == [(0, 0), (1, 1), (2, 2)]
    assert [r[f"videos/{key}/from_timestamp"] for r in episodes] == [0.0, 0.0, 0.0]
    for e, T in enumerate(LENGTHS):
        data = pq.read_table(tmp_path / f"ds/data/chunk-000/file-{e:03d}.parquet")
        assert data.column("index").to_pylist() == list(range(sum(LENGTHS[:e]), sum(LENGTHS[:e + 1])))
        with av.open(str(tmp_path / f"ds/videos/{key}/chunk-000/file-{e:03d}.mp4")) as container:
            assert container.streams.video[0].frames in (0, T)  # 0: the muxer did not count them
            assert len(list(container.decode(video=0))) == T
    import_lerobot(tmp_path / "ds", tmp_path / "back")
    for e in range(3):
        with Episode(source / f"episode_{e}.hdf5") as a, Episode(tmp_path / f"back/episode_{e}.hdf5") as b:
            np.testing.assert_array_equal(a.qpos, b.qpos)
            last = len(a) - 1
            assert abs(b.image("cam_high", last)[..., 2].mean() - a.image("cam_high", last)[..., 2].mean()) < 3


def test_variable_length_list_columns_read_and_broken_metadata_is_named(dataset, tmp_path):
    """Other writers store vectors as plain lists; a wrong width, a missing episodes column or rows that are
    not an episode's own get an error naming the file."""
    plain = tmp_path / "plain"
    shutil.copytree(dataset, plain)
    path = next((plain / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    i = table.schema.get_field_index("observation.state")
    state = table.column(i).cast(pa.list_(pa.float32()))
    pq.write_table(table.set_column(i, "observation.state", state), path)
    import_lerobot(plain, tmp_path / "back")
    with Episode(tmp_path / "back/episode_0.hdf5") as ep:
        np.testing.assert_array_equal(ep.qpos, np.stack(state.to_numpy(zero_copy_only=False)[:LENGTHS[0]]))

    short = state.to_pylist()
    short[5] = short[5][:13]
    pq.write_table(table.set_column(i, "observation.state", pa.array(short, pa.list_(pa.float32()))), path)
    with pytest.raises(EpisodeError, match=r"file-000.parquet: column 'observation.state' holds \[13, 14\] values"):
        import_lerobot(plain, tmp_path / "out")

    for broken, fix, match in (("episodes", "dataset_to_index", "no column 'dataset_to_index'"),
                               ("data", "index", "not exactly episode 1's frames")):
        ds = tmp_path / f"broken_{broken}"
        shutil.copytree(dataset, ds)
        f = next((ds / ("meta/episodes" if broken == "episodes" else "data")).glob("*/*.parquet"))
        t = pq.read_table(f)
        if broken == "episodes":
            t = t.drop_columns([fix])
        else:  # one frame of episode 1 repeated in place of the next: the count still matches
            index = t.column("index").to_numpy().copy()
            index[LENGTHS[0] + 3] = index[LENGTHS[0] + 2]
            t = t.set_column(t.schema.get_field_index("index"), "index", pa.array(index))
        pq.write_table(t, f)
        with pytest.raises(EpisodeError, match=match):
            import_lerobot(ds, tmp_path / "out")
        assert_nothing_written(tmp_path, "out")


def test_a_static_and_a_mobile_export_are_one_robot_type_so_lerobot_merges_them(source, tmp_path):
    """lerobot's merge wants one robot_type (and the same features): a static episode (base action zeros) is the
    same robot as a mobile one, its base's stillness is in the data."""
    static = tmp_path / "static"
    shutil.copytree(source, static)
    for path in static.glob("*.hdf5"):
        with h5py.File(path, "a") as f:
            f["base_action"][...] = 0
    export_lerobot(source, tmp_path / "mobile_ds")
    export_lerobot(static, tmp_path / "static_ds")
    mobile_info, static_info = (json.loads((tmp_path / f"{n}_ds/meta/info.json").read_text())
                                for n in ("mobile", "static"))
    assert mobile_info["robot_type"] == static_info["robot_type"] == "mobile_aloha"
    assert mobile_info["features"] == static_info["features"]
    # and the import takes a dataset of any robot_type
    info = json.loads((tmp_path / "static_ds/meta/info.json").read_text())
    (tmp_path / "static_ds/meta/info.json").write_text(json.dumps({**info, "robot_type": "some_other_arm"}))
    assert import_lerobot(tmp_path / "static_ds", tmp_path / "back")["episodes"] == 3


# What lerobot's delete_episodes and split_dataset write in meta/episodes (lerobot 0.4.2 to 0.6: the row is rebuilt
# from these, every other column is dropped); the data files keep every feature info.json declares.
LEROBOT_EPISODE_COLUMNS = ("episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index")
LEROBOT_EPISODE_PREFIXES = ("data/", "videos/", "meta/episodes/", "stats/")


def test_the_seeds_are_a_declared_feature_so_lerobots_episode_edits_keep_them(dataset, tmp_path):
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["features"]["aloha.attrs"] == {"dtype": "string", "shape": [1], "names": None}
    data = pa.concat_tables([pq.read_table(f) for f in sorted((dataset / "data").glob("*/*.parquet"))])
    attrs = data.column("aloha.attrs").to_pylist()
    start = 0
    for e, T in enumerate(LENGTHS):  # one value per episode, on each of its frames
        assert {json.loads(a)["seed"] for a in attrs[start:start + T]} == {40 + e}
        start += T
    # nothing we need is in an episodes column lerobot drops
    path = dataset / "meta/episodes/chunk-000/file-000.parquet"
    episodes = pq.read_table(path)
    assert all(c in LEROBOT_EPISODE_COLUMNS or c.startswith(LEROBOT_EPISODE_PREFIXES) for c in episodes.column_names)

    # lerobot's delete of episode 1: its rows go, the rest are renumbered, the episodes rows rebuilt
    edited = tmp_path / "edited"
    shutil.copytree(dataset, edited, ignore=shutil.ignore_patterns("videos"))
    kept = pc.invert(pc.equal(data.column("episode_index"), 1))
    rows = data.filter(kept)
    rows = rows.set_column(rows.schema.get_field_index("index"), "index", pa.array(range(len(rows)), pa.int64()))
    episode = rows.column("episode_index").to_numpy()
    rows = rows.set_column(rows.schema.get_field_index("episode_index"), "episode_index",
                           pa.array(np.where(episode == 2, 1, episode), pa.int64()))
    pq.write_table(rows, next((edited / "data").glob("*/*.parquet")))
    old = episodes.to_pylist()
    new = []
    for e, src in enumerate((old[0], old[2])):
        start = LENGTHS[0] if e else 0
        row = {c: src[c] for c in src if c in LEROBOT_EPISODE_COLUMNS or c.startswith(LEROBOT_EPISODE_PREFIXES)}
        new.append({**row, "episode_index": e, "dataset_from_index": start, "dataset_to_index": start + src["length"]})
    pq.write_table(pa.Table.from_pylist(new), edited / "meta/episodes/chunk-000/file-000.parquet")
    shutil.copytree(dataset / "videos", edited / "videos")  # the same frames at the same times: kept as they are
    import_lerobot(edited, tmp_path / "back")
    for e, seed in enumerate((40, 42)):
        with Episode(tmp_path / f"back/episode_{e}.hdf5") as ep:
            assert (ep.attrs["seed"], ep.attrs["task"], ep.sim) == (seed, "open_drawer", True)
            np.testing.assert_allclose(ep.attrs["park_error"], [0.02, 0.04, 0.06])


def test_an_export_that_kept_the_attrs_in_the_episodes_metadata_still_imports_them(dataset, tmp_path):
    """Exports before the aloha.attrs feature wrote them in an episodes column, "aloha/attrs"."""
    old = tmp_path / "old"
    shutil.copytree(dataset, old)
    info = json.loads((old / "meta/info.json").read_text())
    del info["features"]["aloha.attrs"]
    (old / "meta/info.json").write_text(json.dumps(info))
    path = next((old / "data").glob("*/*.parquet"))
    data = pq.read_table(path)
    attrs = data.column("aloha.attrs").to_pylist()
    pq.write_table(data.drop_columns(["aloha.attrs"]), path)
    episodes_path = old / "meta/episodes/chunk-000/file-000.parquet"
    episodes = pq.read_table(episodes_path)
    firsts = [attrs[row["dataset_from_index"]] for row in episodes.to_pylist()]
    pq.write_table(episodes.append_column("aloha/attrs", pa.array(firsts, pa.string())), episodes_path)
    import_lerobot(old, tmp_path / "back")
    for e in range(3):
        with Episode(tmp_path / f"back/episode_{e}.hdf5") as ep:
            assert (ep.attrs["seed"], ep.sim) == (40 + e, True)

    episodes = pq.read_table(episodes_path)
    pq.write_table(episodes.set_column(episodes.schema.get_field_index("aloha/attrs"), "aloha/attrs",
                                       pa.array(["{not json"] * 3, pa.string())), episodes_path)
    with pytest.raises(EpisodeError, match=r"aloha/attrs of episode 0: not readable JSON"):
        import_lerobot(old, tmp_path / "out")
    assert_nothing_written(tmp_path, "out")
