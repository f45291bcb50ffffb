"""Rotations r and r + 8 of the paper's 16 are one physical grasp: same joints, same lifted state, same throw.

``planning.grasp.plan_grasp`` plans theta and theta + pi and executes the one whose pre-grasp IK solution is
nearer the IK seed (the cell's fixed ``grasp_seed``, as the loop calls it). For theta_r and theta_{r+8} =
theta_r + pi it compares the same two tool poses (theta + 2 pi is theta), so the executed wrist, the whole
grasp trajectory and the lifted state the throw starts from are the same, and so is the planned throw. This is
why new models hold 8 rotations over 180 deg (``tossingbot.learning.model``, "Symmetry").
"""

import numpy as np
import pytest

from planning.errors import Unreachable
from planning.grasp import plan_grasp
from planning.kinematics import fk
from planning.throw import plan_throw
from tossingbot.cell.arm import cell_arm, throw_input
from tossingbot.cell.config import load_cell
from tossingbot.learning.model import ModelConfig


@pytest.fixture(scope="module")
def cell_and_arm():
    cell = load_cell()
    return cell, cell_arm(cell)


@pytest.mark.parametrize("xy", [(0.0, -0.5), (0.15, -0.62), (-0.12, -0.42)])
def test_rotation_r_and_r_plus_8_execute_the_same_grasp_and_throw(cell_and_arm, xy):
    cell, arm = cell_and_arm
    paper = ModelConfig(num_rotations=16, rotation_span=2 * np.pi)
    x = np.array([xy[0], xy[1], cell.workspace.z_bottom + 0.03])
    inp = throw_input(cell, min_tcp_height=cell.table_height + 0.03)
    target = cell.boxes.targets[3]
    for r in range(8):
        plans = [plan_grasp(arm, cell.limits, cell.home, x, paper.angle(k), dt=cell.dt, ik_seed=cell.grasp_seed)
                 for k in (r, paper.partner(r))]
        a, b = (p.trajectory for p in plans)
        assert a.q.shape == b.q.shape and a.events == b.events
        np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-8)  # the same joints at every tick: the same wrist
        np.testing.assert_allclose(fk(arm, plans[0].q_grasp), fk(arm, plans[1].q_grasp), rtol=0, atol=1e-9)
        if r % 4 == 0:  # the throw starts from the lifted state: the same plan
            throws = [plan_throw(arm, inp, target, p.trajectory.q[-1]) for p in plans]
            np.testing.assert_allclose(throws[0].trajectory.q, throws[1].trajectory.q, rtol=0, atol=1e-9)
            np.testing.assert_allclose(throws[0].release.velocity, throws[1].release.velocity, rtol=0, atol=1e-9)


def test_which_of_theta_and_theta_plus_pi_runs_depends_on_the_position_unless_the_angle_is_exact(cell_and_arm):
    """The same angle at 0 rad executes theta at one place in the bin and theta + pi at another (the nearer of the
    two to the seed), so the object lies the other way round in the fingers for the same picture; with
    ``either_way=False`` (``--grasp-wrist exact``) theta runs everywhere, and r and r + 8 are two wrist angles."""
    cell, arm = cell_and_arm
    ws, z = cell.workspace, cell.workspace.z_bottom + 0.03
    executed = set()
    for x in np.linspace(ws.x[0] + 0.03, ws.x[1] - 0.03, 6):
        for y in np.linspace(ws.y[0] + 0.03, ws.y[1] - 0.03, 6):
            p = np.array([x, y, z])
            try:
                nearest = plan_grasp(arm, cell.limits, cell.home, p, 0.0, dt=cell.dt, ik_seed=cell.grasp_seed)
            except Unreachable:  # the bin's far corners are out of top-down reach
                continue
            executed.add(round(nearest.theta, 6))
            exact = plan_grasp(arm, cell.limits, cell.home, p, 0.0, dt=cell.dt, ik_seed=cell.grasp_seed,
                               either_way=False)
            assert exact.theta == 0.0
    assert executed == {0.0, round(np.pi, 6)}
    p = np.array([0.0, -0.5, z])
    a, b = (plan_grasp(arm, cell.limits, cell.home, p, t, dt=cell.dt, ik_seed=cell.grasp_seed, either_way=False)
            for t in (0.5, 0.5 + np.pi))
    assert abs(abs(a.q_grasp[5] - b.q_grasp[5]) - np.pi) < 1e-6  # the wrist half a turn apart
