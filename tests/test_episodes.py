"""Tests for episodes.py: the on-disk layout, reading reference files, atomic writes, bad input, CLI."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import av
import cv2
import h5py
import numpy as np
import pytest

import episodes
from episodes import CAMERA_NAMES, Episode, EpisodeError, EpisodeWriter, check_episode, find_episodes

REPO = Path(__file__).resolve().parents[1]
H, W, T = 24, 32, 12


def make_image(t: int, cam_index: int) -> np.ndarray:
    """A smooth, distinct picture per step and camera, so JPEG error stays small."""
    yy, xx = np.mgrid[0:H, 0:W]
    channels = [128 + 100 * np.sin(xx / 6 + t / 3 + cam_index), 128 + 100 * np.cos(yy / 5 + cam_index),
                np.full((H, W), 40.0 * cam_index + t)]
    return np.clip(np.stack(channels, -1), 0, 255).astype(np.uint8)


def make_steps(n: int = T, cams=CAMERA_NAMES, seed: int = 0) -> list[tuple[dict, np.ndarray]]:
    rng = np.random.default_rng(seed)
    steps = []
    for t in range(n):
        obs = {key: rng.normal(size=14).astype(np.float32) for key in ("qpos", "qvel", "effort")}
        obs["images"] = {cam: make_image(t, i) for i, cam in enumerate(cams)}
        steps.append((obs, rng.normal(size=16).astype(np.float32)))
    return steps


def write(out_dir, steps=None, cams=CAMERA_NAMES, **kwargs) -> Path:
    steps = make_steps(cams=cams) if steps is None else steps
    with EpisodeWriter(out_dir, cams, **kwargs) as writer:
        for obs, action in steps:
            writer.add(obs, action)
    return writer.path


def run_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "episodes.py", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=60)


# -----------------------------------------------------------------------------
# round trip and layout


@pytest.mark.parametrize("compress", [False, True])
def test_round_trip(tmp_path, compress):
    steps = make_steps()
    path = write(tmp_path, steps, compress=compress, sim=False, attrs={"task": "wipe", "seed": 3})
    assert path == tmp_path / "episode_0.hdf5"
    with Episode(path) as ep:
        assert len(ep) == T and ep.compressed == compress and ep.sim is False
        assert ep.camera_names == list(CAMERA_NAMES) and ep.image_shape == (H, W, 3)
        assert ep.attrs["task"] == "wipe" and ep.attrs["seed"] == 3
        for key in ("qpos", "qvel", "effort"):
            np.testing.assert_array_equal(getattr(ep, key), np.stack([obs[key] for obs, _ in steps]))
            assert getattr(ep, key).dtype == np.float32
        actions = np.stack([action for _, action in steps])
        np.testing.assert_array_equal(ep.action, actions)
        np.testing.assert_array_equal(ep.base_action, actions[:, 14:])
        assert ep.action.shape == (T, 16) and ep.action.dtype == np.float32
        for t in (0, T - 1):
            for cam, img in ep.images(t).items():
                expected = steps[t][0]["images"][cam]
                assert img.shape == (H, W, 3) and img.dtype == np.uint8
                if compress:
                    assert np.abs(img.astype(int) - expected).mean() < 6
                else:
                    np.testing.assert_array_equal(img, expected)
        video = ep.all_images("cam_high")
        assert video.shape == (T, H, W, 3)
    data = episodes.read_episode(path, cameras=["cam_left_wrist"])
    assert list(data["images"]) == ["cam_left_wrist"]
    assert data["images"]["cam_left_wrist"].shape == (T, H, W, 3)
    assert check_episode(path) == []


@pytest.mark.parametrize("compress", [False, True])
def test_reading_a_frame_does_not_look_its_camera_up_by_path(tmp_path, monkeypatch, compress):
    """A training sample reads three frames; finding a dataset by its path in the file costs 25 times the read
    of a frame, so the datasets found when the file is opened are the ones every read uses."""
    steps = make_steps()
    with Episode(write(tmp_path, steps, compress=compress)) as ep:
        def by_path(self, name):
            raise AssertionError(f"looked up {name!r} by path")
        monkeypatch.setattr(h5py.Group, "__getitem__", by_path)
        monkeypatch.setattr(h5py.Group, "get", by_path)
        img = ep.image("cam_left_wrist", 5)
        monkeypatch.undo()
        assert np.abs(img.astype(int) - steps[5][0]["images"]["cam_left_wrist"]).mean() < (6 if compress else 1e-9)


def test_png_frames_are_lossless_where_jpeg_loses_a_small_object(tmp_path):
    """A 3x3 red square on black, as a small cube looks at 60x80: JPEG at ALOHA's quality 50 subsamples colour
    and turns it dark; PNG gives back every pixel, and the reference reader's cv2.imdecode reads it as well."""
    img = np.zeros((H, W, 3), np.uint8)
    img[10:13, 20:23] = (220, 20, 20)
    steps = [({**obs, "images": {cam: img for cam in CAMERA_NAMES}}, action) for obs, action in make_steps(3)]
    jpeg = write(tmp_path / "jpeg", steps)
    png = write(tmp_path / "png", steps, image_codec="png")
    with Episode(jpeg) as a, Episode(png) as b:
        assert a.attrs["image_codec"] == "jpeg" and b.attrs["image_codec"] == "png" and b.compressed
        np.testing.assert_array_equal(b.image("cam_high", 2), img)
        assert a.image("cam_high", 2)[10:13, 20:23, 0].max() < 150  # the red is gone
    with h5py.File(png) as f:  # the reference reader: cv2.imdecode on the padded bytes
        np.testing.assert_array_equal(cv2.imdecode(f["observations/images/cam_high"][1], 1), img)
    assert check_episode(png) == []


@pytest.mark.parametrize("compress", [False, True])
def test_file_layout(tmp_path, compress):
    cams = ("cam_right_wrist", "cam_high")  # not alphabetical: compress_len rows must follow this order
    steps = make_steps(cams=cams)
    path = write(tmp_path, steps, cams=cams, compress=compress, attrs={"success": True})
    with h5py.File(path, "r") as f:
        assert dict(f.attrs) == {"sim": True, "compress": compress, "success": True,
                                 **({"image_codec": "jpeg"} if compress else {})}
        assert set(f) == {"observations", "action", "base_action"} | ({"compress_len"} if compress else set())
        assert set(f["observations"]) == {"qpos", "qvel", "effort", "images"}
        for key, shape in (("observations/qpos", (T, 14)), ("observations/qvel", (T, 14)),
                           ("observations/effort", (T, 14)), ("action", (T, 14)), ("base_action", (T, 2))):
            assert f[key].shape == shape and f[key].dtype == np.float32, key
        assert list(f["observations/images"]) == list(cams)
        if not compress:
            for i, cam in enumerate(cams):
                ds = f[f"observations/images/{cam}"]
                assert ds.shape == (T, H, W, 3) and ds.dtype == np.uint8 and ds.chunks == (1, H, W, 3)
                np.testing.assert_array_equal(ds[3], make_image(3, i))
            return
        encoded = [[cv2.imencode(".jpg", make_image(t, i), [cv2.IMWRITE_JPEG_QUALITY, 50])[1].reshape(-1)
                    for t in range(T)] for i in range(len(cams))]
        lengths = np.array([[buf.size for buf in row] for row in encoded], np.float32)
        pad = int(lengths.max())
        assert f["compress_len"].dtype == np.float32
        np.testing.assert_array_equal(f["compress_len"][()], lengths)
        for i, cam in enumerate(cams):
            ds = f[f"observations/images/{cam}"]
            assert ds.shape == (T, pad) and ds.dtype == np.uint8 and ds.chunks == (1, pad)
            for t in range(T):
                row, n = ds[t], encoded[i][t].size
                np.testing.assert_array_equal(row[:n], encoded[i][t])
                assert not row[n:].any(), "padding must be zeros"
                assert cv2.imdecode(row, cv2.IMREAD_COLOR) is not None  # how the reference reads it


def write_reference_real(path: Path, compress_len: bool = True) -> list[np.ndarray]:
    """Static-ALOHA style: compressed, no effort, no base_action, cam_low, groups in default order."""
    cams = ["cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"]
    frames = [[make_image(t, i) for t in range(T)] for i in range(len(cams))]
    bufs = [[cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 50])[1].reshape(-1) for img in row]
            for row in frames]
    pad = max(buf.size for row in bufs for buf in row)
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = False
        f.attrs["compress"] = True
        f.create_dataset("observations/qpos", data=rng.normal(size=(T, 14)).astype(np.float32))
        f.create_dataset("observations/qvel", data=rng.normal(size=(T, 14)).astype(np.float32))
        f.create_dataset("action", data=rng.normal(size=(T, 14)).astype(np.float32))
        for i, cam in enumerate(cams):
            data = np.zeros((T, pad), np.uint8)
            for t, buf in enumerate(bufs[i]):
                data[t, :buf.size] = buf
            f.create_dataset(f"observations/images/{cam}", data=data, chunks=(1, pad))
        if compress_len:  # rows in recording order, which is not the group's alphabetical order
            lengths = np.array([[buf.size for buf in row] for row in bufs], np.float32)
            f.create_dataset("compress_len", data=lengths)
    return dict(zip(cams, frames, strict=True))


@pytest.mark.parametrize("compress_len", [True, False])
def test_reads_reference_real_file(tmp_path, compress_len):
    path = tmp_path / "episode_0.hdf5"
    frames = write_reference_real(path, compress_len)
    with Episode(path) as ep:
        assert ep.compressed and not ep.sim
        assert set(ep.camera_names) == {"cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist"}
        np.testing.assert_array_equal(ep.effort, np.zeros((T, 14), np.float32))
        np.testing.assert_array_equal(ep.base_action, np.zeros((T, 2), np.float32))
        assert ep.action.shape == (T, 16) and not ep.action[:, 14:].any()
        for cam in ep.camera_names:
            for t in (0, 5):
                assert np.abs(ep.image(cam, t).astype(int) - frames[cam][t]).mean() < 6, (cam, t)
    with Episode(path, skip_cameras=("cam_low",)) as ep:
        assert "cam_low" not in ep.camera_names and "cam_low" not in ep.images(0)
        assert len(ep.camera_names) == 3
    assert check_episode(path) == []


def test_reads_reference_sim_file(tmp_path):
    path = tmp_path / "episode_0.hdf5"
    images = np.stack([make_image(t, 0) for t in range(T)])
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = True  # no compress attr in reference sim files
        for key in ("observations/qpos", "observations/qvel", "action"):
            f.create_dataset(key, data=np.full((T, 14), 0.5))  # no dtype given: float64 here
        f.create_dataset("observations/images/top", data=images, chunks=(1, H, W, 3))
    with Episode(path) as ep:
        assert ep.sim and not ep.compressed and ep.camera_names == ["top"]
        assert ep.qpos.dtype == np.float32 and ep.action.shape == (T, 16)
        np.testing.assert_array_equal(ep.effort, 0)
        np.testing.assert_array_equal(ep.all_images("top"), images)


# -----------------------------------------------------------------------------
# atomic writing


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_interrupted_episode_leaves_nothing(tmp_path, compress, exc):
    with pytest.raises(exc):
        with EpisodeWriter(tmp_path, CAMERA_NAMES, compress=compress) as writer:
            for obs, action in make_steps(3):
                writer.add(obs, action)
            assert len(list(tmp_path.iterdir())) == 1  # only the hidden temporary file
            assert not list(tmp_path.glob("episode_*.hdf5"))
            raise exc()
    assert list(tmp_path.iterdir()) == []
    assert writer.path is None


def test_discard_and_empty_close_leave_nothing(tmp_path):
    writer = EpisodeWriter(tmp_path, CAMERA_NAMES)
    obs, action = make_steps(1)[0]
    writer.add(obs, action)
    writer.discard()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(EpisodeError, match="no steps"):
        EpisodeWriter(tmp_path, CAMERA_NAMES).close()
    assert list(tmp_path.iterdir()) == []


def test_failure_during_close_leaves_nothing(tmp_path):
    with pytest.raises(EpisodeError, match="'bad'"):
        with EpisodeWriter(tmp_path, CAMERA_NAMES) as writer:
            obs, action = make_steps(1)[0]
            writer.add(obs, action)
            writer.attrs["bad"] = object()  # set late, so it only fails when close() writes it
    assert list(tmp_path.iterdir()) == []


def test_first_free_index(tmp_path):
    (tmp_path / "episode_0.hdf5").write_bytes(b"keep 0")
    (tmp_path / "episode_2.hdf5").write_bytes(b"keep 2")
    assert write(tmp_path, make_steps(2)).name == "episode_1.hdf5"
    assert write(tmp_path, make_steps(2)).name == "episode_3.hdf5"
    assert (tmp_path / "episode_0.hdf5").read_bytes() == b"keep 0"
    assert (tmp_path / "episode_2.hdf5").read_bytes() == b"keep 2"
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"episode_{i}.hdf5" for i in range(4)]


def test_publish_without_hard_links(tmp_path, monkeypatch):
    def no_link(src, dst):
        raise PermissionError(1, "Operation not permitted")  # what vfat answers

    monkeypatch.setattr(episodes.os, "link", no_link)
    (tmp_path / "episode_0.hdf5").write_bytes(b"keep 0")
    path = write(tmp_path, make_steps(2))
    assert path.name == "episode_1.hdf5" and len(Episode(path)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_0.hdf5", "episode_1.hdf5"]


# -----------------------------------------------------------------------------
# bad input


def test_add_rejects_bad_steps(tmp_path):
    obs, action = make_steps(1)[0]
    writer = EpisodeWriter(tmp_path, CAMERA_NAMES)
    images = obs["images"]
    cases = [
        ({**obs, "qpos": np.zeros(13)}, action, "qpos"),
        ({k: v for k, v in obs.items() if k != "qvel"}, action, "qvel"),
        ({**obs, "effort": np.array(["a"] * 14)}, action, "effort"),
        (obs, np.zeros(14), "action"),
        ({**obs, "images": {**images, "cam_high": np.zeros((H, W, 3), np.float32)}}, action, "cam_high"),
        ({**obs, "images": {**images, "cam_left_wrist": images["cam_left_wrist"][..., 0]}}, action, "left"),
        ({**obs, "images": {"cam_high": images["cam_high"]}}, action, "cam_left_wrist"),
        ({**obs, "images": None}, action, "images"),
    ]
    for bad_obs, bad_action, field in cases:
        with pytest.raises(EpisodeError, match=field):
            writer.add(bad_obs, bad_action)
    assert len(writer) == 0  # rejected steps change nothing
    writer.add(obs, action)
    small = {cam: img[:10] for cam, img in obs["images"].items()}
    with pytest.raises(EpisodeError, match=r"cam_high.*shape \(10, 32, 3\)"):
        writer.add({**obs, "images": small}, action)
    assert writer.close().name == "episode_0.hdf5" and len(Episode(writer.path)) == 1


def test_writer_rejects_bad_settings(tmp_path):
    with pytest.raises(EpisodeError, match="unique"):
        EpisodeWriter(tmp_path, ["cam_high", "cam_high"])
    with pytest.raises(EpisodeError, match="sim"):
        EpisodeWriter(tmp_path, CAMERA_NAMES, attrs={"sim": False})
    with pytest.raises(EpisodeError, match="'note'"):
        EpisodeWriter(tmp_path, CAMERA_NAMES, attrs={"note": None})
    with pytest.raises(EpisodeError, match="image_codec must be one of"):
        EpisodeWriter(tmp_path, CAMERA_NAMES, image_codec="webp")
    assert list(tmp_path.iterdir()) == []


def edit(path: Path, fn) -> Path:
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


def delete(key):
    return lambda path: edit(path, lambda f: f.__delitem__(key))


def replace(key, data):
    def fn(f):
        del f[key]
        f.create_dataset(key, data=data)
    return lambda path: edit(path, fn)


def cut_in_half(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def bad_files(tmp_path: Path) -> list[tuple[Path, str]]:
    """Damaged copies of a good episode, each with the text its error must contain."""
    def damaged(name, key, damage):
        path = write(tmp_path / name)
        damage(path)
        return path, key

    zeros = np.zeros
    return [
        damaged("truncated", "HDF5", cut_in_half),
        damaged("random", "HDF5", lambda path: path.write_bytes(np.random.default_rng(0).bytes(5000))),
        damaged("no_action", "/action", delete("action")),
        damaged("no_qpos", "/observations/qpos", delete("observations/qpos")),
        damaged("no_images", "/observations/images", delete("observations/images")),
        damaged("qpos_shape", "/observations/qpos", replace("observations/qpos", zeros((T, 13), np.float32))),
        damaged("action_len", "/action", replace("action", zeros((T - 1, 14), np.float32))),
        damaged("base_shape", "/base_action", replace("base_action", zeros((T, 3), np.float32))),
        damaged("compress_len", "/compress_len", replace("compress_len", zeros((2, T), np.float32))),
        damaged("image_rank", "/observations/images/cam_high",
                replace("observations/images/cam_high", zeros((T, 4, 4), np.uint8))),
    ]


def test_bad_files_raise_and_are_reported(tmp_path):
    for path, key in bad_files(tmp_path):
        with pytest.raises(EpisodeError) as info:
            Episode(path)
        assert str(path) in str(info.value) and key in str(info.value), str(info.value)
        problems = check_episode(path)
        assert len(problems) == 1 and str(path) in problems[0] and key in problems[0], problems


def test_unknown_camera(tmp_path):
    path = write(tmp_path)
    with pytest.raises(EpisodeError, match=r"cam_nope.*cam_high") as info:
        Episode(path, cameras=["cam_high", "cam_nope"])
    assert str(path) in str(info.value)
    with Episode(path, cameras=["cam_left_wrist"]) as ep:
        assert ep.camera_names == ["cam_left_wrist"]
        with pytest.raises(EpisodeError, match=r"cam_nope.*cam_high"):
            ep.image("cam_nope", 0)
        with pytest.raises(IndexError):
            ep.image("cam_high", T)


def test_corrupt_frame_and_nan_are_reported(tmp_path):
    path = write(tmp_path)

    def damage(f):
        f["observations/images/cam_left_wrist"][4] = 7  # a row of garbage instead of a JPEG
        qpos = f["observations/qpos"][()]
        qpos[2, 3] = np.nan
        f["observations/qpos"][()] = qpos

    edit(path, damage)
    with Episode(path) as ep:
        ep.image("cam_left_wrist", 3)
        with pytest.raises(EpisodeError, match=r"cam_left_wrist.*t=4") as info:
            ep.image("cam_left_wrist", 4)
        assert str(path) in str(info.value)
    problems = check_episode(path)
    assert len(problems) == 2
    assert "qpos" in problems[0] and "t=2" in problems[0] and "left_forearm_roll" in problems[0]
    assert "cam_left_wrist" in problems[1] and "1 of 12" in problems[1]


def test_find_episodes(tmp_path):
    for rel in ("a/episode_10.hdf5", "a/episode_2.hdf5", "a/sub/episode_1.hdf5", "a/.episode-x.hdf5.tmp",
                "a/notes.txt"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    found = [p.relative_to(tmp_path).as_posix() for p in find_episodes(tmp_path / "a")]
    assert found == ["a/episode_2.hdf5", "a/episode_10.hdf5", "a/sub/episode_1.hdf5"]
    with pytest.raises(EpisodeError, match="missing"):
        find_episodes(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(EpisodeError, match="empty"):
        find_episodes([tmp_path / "a", tmp_path / "empty"])


# -----------------------------------------------------------------------------
# command line


def test_cli_check(tmp_path):
    good = write(tmp_path / "data")
    bad = write(tmp_path / "data")
    bad.write_bytes(bad.read_bytes()[:1000])
    result = run_cli("check", tmp_path / "data")
    assert result.returncode == 1
    assert f"OK  {good}" in result.stdout and f"BAD {bad}" in result.stdout
    assert "Traceback" not in result.stderr

    bad.unlink()
    assert run_cli("check", tmp_path / "data").returncode == 0
    for folder in (tmp_path / "missing", tmp_path / "empty"):
        folder.parent.mkdir(exist_ok=True)
        if folder.name == "empty":
            folder.mkdir()
        result = run_cli("check", folder)
        assert result.returncode == 1 and str(folder) in result.stderr and "Traceback" not in result.stderr


def test_a_file_that_crashes_the_hdf5_library_is_reported_not_fatal(tmp_path, monkeypatch, capsys):
    good = write(tmp_path / "data")
    assert episodes.check_episode_isolated(good) == []
    truncated = write(tmp_path / "data")
    truncated.write_bytes(truncated.read_bytes()[:1000])
    assert episodes.check_episode_isolated(truncated) == episodes.check_episode(truncated) != []

    def crashes(path):  # what a file does that HDF5 mis-parses into a wild pointer
        os.kill(os.getpid(), signal.SIGSEGV)

    monkeypatch.setattr(episodes, "check_episode", crashes)
    [problem] = episodes.check_episode_isolated(good)
    assert str(good) in problem and "crashed the HDF5 library (signal 11)" in problem
    truncated.unlink()
    assert episodes.main(["check", str(tmp_path / "data")]) == 1  # the checker lives on to report it
    assert f"BAD {good}: reading it crashed" in capsys.readouterr().out


def test_cli_info_and_video(tmp_path):
    path = write(tmp_path, compress=True)
    write(tmp_path, make_steps(5), compress=True)
    result = run_cli("info", tmp_path)
    assert result.returncode == 0, result.stderr
    for text in ("2 episodes", "17 steps", "min 5", "max 12", "cam_right_wrist", "24x32x3", "JPEG",
                 "left_waist", "right_gripper", "base_linear", "base_angular"):
        assert text in result.stdout, text

    result = run_cli("video", path)
    assert result.returncode == 0, result.stderr
    mp4, png = tmp_path / "episode_0.mp4", tmp_path / "episode_0_actions.png"
    assert mp4.stat().st_size > 0 and png.read_bytes()[:4] == b"\x89PNG"
    video = cv2.VideoCapture(str(mp4))
    ok, frame = video.read()
    video.release()
    assert ok and frame.shape == (H, 3 * W, 3)
    with av.open(str(mp4)) as container:  # what browsers play: H.264 in yuv420p, frames stamped i / fps
        stream = container.streams.video[0]
        assert (stream.codec_context.name, stream.codec_context.pix_fmt) == ("h264", "yuv420p")
        times = [frame.time for frame in container.decode(stream)]
    assert times == pytest.approx(np.arange(12) * 0.02, abs=1e-4)

    out = tmp_path / "videos" / "clip.mp4"
    out.parent.mkdir()
    assert run_cli("video", path, "--out", out, "--fps", 25).returncode == 0
    assert out.exists() and (out.parent / "clip_actions.png").exists()


def key_frames(path: Path) -> list[int]:
    with av.open(str(path)) as container:
        return [i for i, frame in enumerate(container.decode(video=0)) if frame.key_frame]


def test_dataset_videos_seek_to_any_frame_and_watched_ones_are_smaller(tmp_path):
    """LeRobot's readers decode a frame by seeking to the key frame before it: a key frame every second frame.
    A rollout video is watched from its start: the encoder's own spacing, several times smaller."""
    rng = np.random.default_rng(0)
    scene = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    frames = [np.roll(scene, t, axis=1) for t in range(60)]  # a panning view: each frame differs a little
    seekable = episodes.VideoWriter(tmp_path / "dataset.mp4")
    for frame in frames:
        seekable.write(frame)
    seekable.close()
    watched = episodes.write_mp4(frames, tmp_path / "watched.mp4")
    assert key_frames(tmp_path / "dataset.mp4") == list(range(0, 60, 2))
    assert key_frames(watched) == [0]
    assert watched.stat().st_size < (tmp_path / "dataset.mp4").stat().st_size / 2


def test_digest_changes_with_the_data_and_nothing_else(tmp_path, monkeypatch):
    """A result names its demonstrations by digest, so a re-recording must match it and any edit must not."""
    first = write(tmp_path / "a", compress=True)
    write(tmp_path / "b", compress=True)  # the same steps, another folder, other file timestamps
    assert episodes.digest(tmp_path / "a") == episodes.digest(tmp_path / "b")
    # the same values laid out otherwise (chunked and gzip-compressed): still the same data
    (tmp_path / "c").mkdir()
    with h5py.File(first, "r") as src, h5py.File(tmp_path / "c" / first.name, "w") as dst:
        for name in episodes._dataset_names(src):
            dst.create_dataset(name, data=src[name][()], chunks=True, compression="gzip")
        assert dst["action"].chunks != src["action"].chunks
    assert episodes.digest(tmp_path / "c") == episodes.digest(tmp_path / "a")
    whole = episodes.digest(tmp_path / "a")
    monkeypatch.setattr(episodes, "DIGEST_BLOCK_BYTES", 200)  # 3 rows of 14 floats at a time, frames 1 row each
    assert episodes.digest(tmp_path / "a") == whole
    monkeypatch.undo()
    with h5py.File(tmp_path / "b" / first.name, "r+") as f:
        f["base_action"][3, 1] += 1e-3  # one base label
    assert episodes.digest(tmp_path / "b") != episodes.digest(tmp_path / "a")
    with h5py.File(tmp_path / "c" / first.name, "r+") as f:
        f["observations/images/cam_high"][5, 100] ^= 1  # one byte of one frame
    assert episodes.digest(tmp_path / "c") != episodes.digest(tmp_path / "a")
    write(tmp_path / "a", make_steps(5), compress=True)  # one more episode
    assert episodes.digest(tmp_path / "a") != episodes.digest(tmp_path / "b")
    assert f"digest   sha256 {episodes.digest(tmp_path / 'a')}" in run_cli("info", tmp_path / "a").stdout


def test_cli_errors_are_one_line(tmp_path):
    junk = tmp_path / "episode_0.hdf5"
    junk.write_bytes(b"not hdf5")
    for args in (("video", junk), ("info", tmp_path), ("video", tmp_path / "missing.hdf5")):
        result = run_cli(*args)
        assert result.returncode == 1, args
        assert "Traceback" not in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert str(args[1]) in result.stderr or str(junk) in result.stderr


def test_a_new_recording_removes_the_temporary_files_of_dead_recorders_only(tmp_path):
    """A recorder killed mid-episode leaves its hidden temporary file; the next writer in the folder deletes it,
    but never one whose recorder is still running (another process's, or its own)."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a process id that no longer runs
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        names = [f".episode-{dead.pid}-abc.hdf5.tmp", f".episode-{alive.pid}-def.hdf5.tmp", ".episode-old.hdf5.tmp"]
        for name in names:
            (tmp_path / name).write_bytes(b"half an episode")
        path = write(tmp_path)
        left = sorted(p.name for p in tmp_path.iterdir())
        assert left == sorted([path.name, names[1], names[2]])  # the dead one's went; the live one's and the
        assert find_episodes(tmp_path) == [path]                  # unattributable one stay
    finally:
        alive.kill()
        alive.wait()


@pytest.mark.parametrize("hard_links", [True, False])
def test_an_episode_file_gets_the_mode_the_umask_gives_like_every_other_output(tmp_path, monkeypatch, hard_links):
    """The temporary file comes from mkstemp, which makes it owner-only (0600); the published episode is
    0666 less the umask, as a plain open() gives, so another user of the machine (a trainer) can read it."""
    def no_link(src, dst):
        raise PermissionError(1, "Operation not permitted")

    if not hard_links:  # published by replacing a placeholder, not by a link: the same mode
        monkeypatch.setattr(episodes.os, "link", no_link)
    old = os.umask(0o022)
    try:
        path = write(tmp_path / "shared", make_steps(2))
        os.umask(0o077)
        private = write(tmp_path / "private", make_steps(2))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644
    assert private.stat().st_mode & 0o777 == 0o600  # the umask's choice, not a fixed mode


def test_messages_count_one_in_the_singular(tmp_path, capsys):
    assert episodes.counted(1, "file") == "1 file" and episodes.counted(0, "file") == "0 files"
    path = write(tmp_path / "data", make_steps(1))
    assert episodes.main(["check", str(tmp_path / "data")]) == 0
    assert "1 file checked, 0 bad" in capsys.readouterr().out
    assert episodes.main(["check", str(tmp_path / "data"), str(tmp_path / "missing")]) == 1
    assert "1 file checked, 0 bad, 1 folder missing or empty" in capsys.readouterr().out
    episodes.main(["info", str(tmp_path / "data")])
    assert f"{tmp_path / 'data'}: 1 episode, 1 step (" in capsys.readouterr().out
    with h5py.File(path, "a") as f:
        f["action"][0, 3] = np.nan
    [problem] = check_episode(path)
    assert "action has 1 NaN/inf value (first at t=0" in problem
    with Episode(path) as ep, pytest.raises(IndexError, match="an episode of 1 step$"):
        ep.image(CAMERA_NAMES[0], 1)


def test_the_lerobot_commands_moved_to_lerobot_formats_cli(tmp_path, capsys):
    for old, new in (("export-lerobot", "export DIR OUT"), ("import-lerobot", "import ROOT OUT")):
        with pytest.raises(SystemExit) as e:
            episodes.main([old, str(tmp_path / "in"), str(tmp_path / "out")])
        assert e.value.code == 2
        assert f"{old} has moved: use `python lerobot_format.py {new}`" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        episodes.main(["--help"])
    assert "lerobot" not in capsys.readouterr().out  # not listed among this CLI's commands
