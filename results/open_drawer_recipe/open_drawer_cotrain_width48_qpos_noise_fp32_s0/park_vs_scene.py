"""How much of each scene's layout a policy's parking follows: a diagnosis of the navigation.

For every trial that reached the cabinet, the scene is rebuilt from its seed (no rendering) and the stop's
error across the cabinet is fitted by least squares to the layout the image shows: the cabinet's sideways
offset and yaw, and the base's starting yaw. A policy that steered by the image would leave an error
unrelated to the layout (as the expert does: its error is a random draw per scene); one that drives the
same path whatever it sees leaves an error of minus the cabinet's offset, a coefficient near -1.

    python results/open_drawer_cotrain_width48_qpos_noise_fp32_s0/park_vs_scene.py RESULTS.json [...]
"""
import json
import math
import sys

import numpy as np

from sim_env import SimEnv


def layout_fit(env: SimEnv, results: str) -> tuple[int, np.ndarray, float]:
    """Stops, the coefficients (cabinet y per m, cabinet yaw per rad, start yaw per rad, constant) and R^2."""
    X, y = [], []
    for t in json.load(open(results))["trials"]:
        park = t.get("park")
        if not (park and park.get("navigated")):
            continue
        env.reset(t["seed"])
        T = env.task.T_cab
        cab_yaw = math.remainder(math.atan2(T[1, 0], T[0, 0]) - math.pi, 2 * math.pi)  # 0: facing the start
        X.append([T[1, 3], cab_yaw, env.task.base_start[2], 1.0])
        y.append(park["across_m"])
    X, y = np.array(X), np.array(y)
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    r2 = 1.0 - ((y - X @ coef) ** 2).sum() / ((y - y.mean()) ** 2).sum()
    return len(y), coef, float(r2)


if __name__ == "__main__":
    env = SimEnv("open_drawer", cameras=())
    print("| results | stops | across per m of cabinet y | per rad of cabinet yaw | per rad of start yaw | R^2 |")
    print("|---|---|---|---|---|---|")
    for path in sys.argv[1:]:
        n, c, r2 = layout_fit(env, path)
        print(f"| {path} | {n} | {c[0]:.2f} | {c[1]:.2f} | {c[2]:.2f} | {r2:.2f} |")
