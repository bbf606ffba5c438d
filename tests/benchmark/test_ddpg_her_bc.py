"""The Q-filtered behaviour-cloning loss of Nair et al. (2018) on hand cases."""

from __future__ import annotations

import pytest
import torch

from benchmark.core.ddpg import ActorLossInputs
from benchmark.methods.ddpg_her_bc import (
    DDPGHERBCConfig,
    behaviour_cloning_loss,
    q_filter_mask,
    q_filtered_bc_actor_loss,
)


def test_q_filter_mask_on_a_hand_case() -> None:
    q_demo = torch.tensor([1.0, -2.0, 0.5, -0.1])
    q_policy = torch.tensor([0.0, -1.0, 0.5, -0.2])
    # Strictly better demo actions only: ties are not cloned.
    assert q_filter_mask(q_demo, q_policy).tolist() == [True, False, False, True]


def test_bc_loss_sums_squared_errors_of_kept_rows() -> None:
    pi = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5, -0.5]])
    demo = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.5, 0.5]])
    mask = torch.tensor([True, False, True])
    # rows 0 and 2: 1 + 0 and 0 + 1
    assert behaviour_cloning_loss(pi, demo, mask).item() == pytest.approx(2.0)


class _Batch:
    def __init__(self, action: torch.Tensor, is_demo: torch.Tensor) -> None:
        self.action = action
        self.is_demo = is_demo


def test_actor_loss_clones_only_filtered_demo_rows() -> None:
    config = DDPGHERBCConfig(primary_loss_weight=0.001, bc_loss_weight=0.0078)
    pi = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]], requires_grad=True)
    action = torch.tensor([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    inputs = ActorLossInputs(
        batch=_Batch(action, torch.tensor([False, True, True, True])),  # type: ignore[arg-type]
        pi=pi, q_pi=torch.tensor([-1.0, -1.0, -1.0, -1.0]),
        q_data=torch.tensor([5.0, 0.0, -2.0, -0.5]),  # row 0: agent; rows 1, 3 pass
        max_action=1.0, action_l2=1.0,
    )
    loss, diagnostics = q_filtered_bc_actor_loss(config)(inputs)
    primary = 1.0 + 0.0  # -mean(Q) = 1, pi = 0 so no L2 term
    bc = 1.0 + 2.0  # rows 1 and 3
    assert loss.item() == pytest.approx(0.001 * primary + 0.0078 * bc)
    assert diagnostics["q_filter_pass_rate"].item() == pytest.approx(2 / 3)
    unfiltered = q_filtered_bc_actor_loss(DDPGHERBCConfig(q_filter=False))(inputs)[0]
    assert unfiltered.item() == pytest.approx(0.001 * primary + 0.0078 * (1.0 + 1.0 + 2.0))


def test_config_validates_demo_fields() -> None:
    with pytest.raises(ValueError, match="demo_batch_size"):
        DDPGHERBCConfig(demo_batch_size=0)
    with pytest.raises(ValueError, match="gamma"):
        DDPGHERBCConfig(gamma=1.0)
