"""Learning reaches behaviour: a policy trained by the suite does, in the sim, what an untrained one cannot.

A falling loss is not enough: wrong normalization, a broken chunk executor or a policy that ignores its
inputs all pass a loss test and leave the robot doing nothing useful. Here a tiny ACT learns one short
scripted demonstration (the right arm reaching down and closing on the cube of `transfer_cube`) and is
rolled out closed loop in that scene. Trained, its hand closes in on the cube; through the same pipeline
with the learning rate at zero (the same statistics, executor and initial weights) it stays centimetres
away. (With frozen batch norm in its backbone the `tiny` preset learned to ignore its inputs and missed
too; see act.py.)
"""

from pathlib import Path

import numpy as np
import pytest

import teleop
from cotrain import TrainConfig, load_policy, train
from evaluate import ChunkExecutor, Timing, policy_trial
from sim_env import SimEnv

SEED = 0            # the scene of the demonstration and of the rollouts
DEMO_STEPS = 110    # the expert has closed the right gripper on the cube by step 105


def rollout(ckpt: Path) -> tuple[float, int]:
    """Closest approach (m) of the right hand to the cube in a closed-loop rollout, and the stages done."""
    policy = load_policy(ckpt)
    env = SimEnv("transfer_cube", image_size=policy.image_size, cameras=policy.camera_names)
    try:
        executor = ChunkExecutor(policy.chunk_size)  # a query every chunk, as evaluate.py's default
        closest, stage = np.inf, 0
        for obs in policy_trial(env, policy, executor, SEED, DEMO_STEPS, Timing()):
            hand, cube = env.tcp_pose("right")[:3, 3], env.object_pose(env.task.cube)[0]
            closest, stage = min(closest, float(np.linalg.norm(hand - cube))), max(stage, obs["stage"])
        return closest, stage
    finally:
        env.close()


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("grasp_demo")
    teleop.main(["--sim", "--task", "transfer_cube", "--episodes", "1", "--max-tries", "1", "--seed", str(SEED),
                 "--episode-len", str(DEMO_STEPS), "--keep-failed", "--cameras", "cam_high",
                 "--image-size", "24", "32", "--out", str(out)])  # too short for the whole task: kept as failed
    assert len(list(out.glob("*.hdf5"))) == 1
    return out


def trained(demo: Path, out: Path, **overrides) -> Path:
    train(TrainConfig(mobile=[str(demo)], preset="tiny", batch_size=16, train_ratio=1.0, workers=0, device="cpu",
                      val_batches=1, out=str(out), **overrides))
    return out / "policy_last.ckpt"


def test_a_trained_policy_reaches_the_cube_an_untrained_one_does_not(demo, tmp_path):
    untrained, _ = rollout(trained(demo, tmp_path / "untrained", steps=1, val_every=1, lr=0.0, lr_backbone=0.0))
    # about 20 s on two cores; the learning rate decays to zero by the last step. (Trained with seeds 0-3 the
    # hand came within 0.9-1.2 cm and closed on the cube; untrained it stays 8.8 cm away.)
    closest, stage = rollout(trained(demo, tmp_path / "trained", steps=500, val_every=500,
                                     lr_schedule="cosine", warmup_steps=50))
    assert untrained > 0.04, f"untrained, the hand came within {100 * untrained:.1f} cm of the cube"
    assert closest < 0.02, (f"trained, the hand came no closer than {100 * closest:.1f} cm to the cube "
                            f"(untrained: {100 * untrained:.1f} cm; stages done: {stage})")
