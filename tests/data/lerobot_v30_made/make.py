"""Writes this folder's dataset with lerobot 0.4.2 (in an environment that has it): python make.py OUT"""

import shutil
import sys

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root = sys.argv[1]
shutil.rmtree(root, ignore_errors=True)
joints = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
names = [f"{side}_{j}" for side in ("left", "right") for j in joints]
camera = {"shape": (48, 64, 3), "names": ["height", "width", "channels"]}
features = {"observation.state": {"dtype": "float32", "shape": (14,), "names": names},
            "observation.effort": {"dtype": "float32", "shape": (14,), "names": names},
            "action": {"dtype": "float32", "shape": (14,), "names": names},
            "observation.images.cam_high": {"dtype": "video", **camera},
            "observation.images.cam_low": {"dtype": "image", **camera}}
ds = LeRobotDataset.create("local/made", fps=50, features=features, root=root, robot_type="aloha", use_videos=True)
rng = np.random.default_rng(0)
for e, T in enumerate((15, 9)):
    for t in range(T):
        y, x = np.mgrid[:48, :64]
        img = np.stack([x * 3, y * 4, np.full_like(x, 40 + 9 * t)], -1).astype(np.uint8)
        ds.add_frame({"observation.state": np.full(14, e + t / 100, np.float32),
                      "observation.effort": rng.normal(size=14).astype(np.float32),
                      "action": np.full(14, -(e + t / 100), np.float32),
                      "observation.images.cam_high": img, "observation.images.cam_low": img[::-1].copy(),
                      "task": f"task {e}"})
    ds.save_episode()
ds.finalize()
print("made", ds.num_episodes, ds.num_frames)
