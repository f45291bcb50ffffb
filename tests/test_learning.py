"""A learning test that cannot pass by chance: residual physics compensates a systematic speed bias.

The cell's physics is replaced by ballistics with an injected bias (the object leaves at 85 % of the
commanded release speed, as after a too-early release); every throw's landing point is where that biased
flight lands. The real network, trainer, replay buffer and labels of the app learn from those landings.
Residual-physics starts as Physics-only (the fresh residual is exactly 0) and must cut the landing error
by more than half within 100 updates; Physics-only cannot change its throws, so its error stays.
"""

import tempfile

import numpy as np
import pytest
import torch

from planning.ballistics import horizontal_speed_for_landing, landing_point, plan_release
from tossingbot.learning.learner import Learner, TrainerConfig, native_bf16
from tossingbot.learning.methods import get_method
from tossingbot.learning.model import build_model
from tossingbot.learning.replay import ReplayBuffer, Sample

BIAS = 0.85  # fraction of the commanded release speed the object leaves with
H, W = 140, 180
ROW, COL, ROT = 70, 90, 0


def run_method(method: str, updates: int = 100, precision: str = "fp32") -> list[float]:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    height = (rng.random((H, W)) * 0.05).astype(np.float32)

    def prepare(c, h):
        return np.concatenate([(c.transpose(2, 0, 1) / 255.0 - 0.5) / 0.25, ((h - 0.02) / 0.02)[None]]).astype(
            np.float32)

    torch.set_num_threads(1)
    model = build_model("cpu", width=0.125, seed=0)
    learner = Learner(model, prepare, TrainerConfig(precision=precision))
    replay = ReplayBuffer(tempfile.mkdtemp(), seed=0)
    errors = []
    m = get_method(method)
    for _ in range(updates):
        rho, az = rng.uniform(1.0, 1.28), rng.uniform(-0.26, 0.78)
        p = np.array([rho * np.cos(az), rho * np.sin(az), 0.0])
        rel = plan_release(p, 0.7, 0.04)
        model.eval()
        with torch.no_grad():
            maps = model.forward_rotation(learner._input(color, height), rel.horizontal_speed, ROT)
        out = float(maps.throw[ROW, COL])
        v, _ = m.throw_speed(rel.horizontal_speed, out, 0.0, rng, 5.0)
        landed = landing_point(rel.position, rel.velocity / rel.horizontal_speed * v * BIAS, p[2])
        errors.append(float(np.linalg.norm(landed[:2] - p[:2])))
        v_hat_landed = horizontal_speed_for_landing(rel.position, landed)
        replay.add(Sample(color, height, ROT, ROW, COL, v_hat_landed, 1, m.throw_label(v, v_hat_landed)))
        s = replay.sample()
        replay.update_priority(s.id, learner.train_step(s)["priority"])
    return errors


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_residual_physics_learns_a_speed_bias_that_physics_only_cannot(precision):
    if precision == "bf16" and not native_bf16("cpu"):
        pytest.skip("this CPU has no native bf16 (the run uses fp32 here)")
    res = run_method("residual", precision=precision)
    phys = run_method("physics", precision=precision)
    assert np.mean(phys[:10]) > 0.1  # the bias is large: > 10 cm
    assert np.mean(res[:10]) > 0.8 * np.mean(phys[:10])  # a fresh residual model throws as physics does
    assert np.mean(res[-10:]) < 0.5 * np.mean(res[:10])
    assert np.mean(phys[-10:]) > 0.8 * np.mean(phys[:10])
