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


def test_config_defaults_bounds_and_messages() -> None:
    config = DDPGHERBCConfig()
    assert (config.demo_batch_size, config.primary_loss_weight, config.bc_loss_weight,
            config.q_filter, config.relabel_demos, config.demos_feed_normalizers) == (
        128, 0.001, 0.0078, True, True, True)
    assert DDPGHERBCConfig(demo_batch_size=1, primary_loss_weight=0.0,
                           bc_loss_weight=0.0).demo_batch_size == 1
    with pytest.raises(ValueError) as error:
        DDPGHERBCConfig(demo_batch_size=0)
    assert str(error.value) == "config field 'demo_batch_size': must be >= 1; got 0"
    for name in ("primary_loss_weight", "bc_loss_weight"):
        with pytest.raises(ValueError) as error:
            DDPGHERBCConfig(**{name: -0.5})
        assert str(error.value) == f"config field {name!r}: must be >= 0; got -0.5"


def test_actor_loss_in_action_units_with_its_diagnostics() -> None:
    config = DDPGHERBCConfig(primary_loss_weight=0.5, bc_loss_weight=2.0)
    pi = torch.tensor([[1.0, 0.0], [0.0, -1.0]], requires_grad=True)
    action = torch.tensor([[2.0, 0.0], [0.0, 1.0]])
    inputs = ActorLossInputs(
        batch=_Batch(action, torch.tensor([True, True])),  # type: ignore[arg-type]
        pi=pi, q_pi=torch.tensor([-1.0, -3.0], requires_grad=True),
        q_data=torch.tensor([0.0, -4.0]),  # row 0 passes the filter, row 1 does not
        max_action=2.0, action_l2=1.0)
    loss, diagnostics = q_filtered_bc_actor_loss(config)(inputs)
    # primary: -mean(Q) = 2, plus mean((pi / 2)^2) = (0.25 + 0.25) / 4 = 0.125
    # cloning in units of max_action: row 0, ((1 - 2) / 2)^2 = 0.25
    assert diagnostics["primary_actor_loss"].item() == pytest.approx(2.125)
    assert diagnostics["bc_loss"].item() == pytest.approx(0.25)
    assert loss.item() == pytest.approx(0.5 * 2.125 + 2.0 * 0.25)
    assert diagnostics["q_filter_pass_rate"].item() == pytest.approx(0.5)
    assert not diagnostics["bc_loss"].requires_grad
    assert not diagnostics["primary_actor_loss"].requires_grad
    loss.backward()  # the filter compares detached Q values: no gradient through it
    torch.testing.assert_close(inputs.q_pi.grad, torch.tensor([-0.25, -0.25]))


def test_pass_rate_without_demo_rows_is_zero() -> None:
    inputs = ActorLossInputs(
        batch=_Batch(torch.zeros(2, 1), torch.tensor([False, False])),  # type: ignore[arg-type]
        pi=torch.zeros(2, 1), q_pi=torch.zeros(2), q_data=torch.ones(2), max_action=1.0,
        action_l2=0.0)
    _, diagnostics = q_filtered_bc_actor_loss(DDPGHERBCConfig())(inputs)
    assert diagnostics["q_filter_pass_rate"].item() == 0.0
    assert diagnostics["bc_loss"].item() == 0.0


def test_pass_rate_of_a_single_demo_row() -> None:
    inputs = ActorLossInputs(
        batch=_Batch(torch.zeros(2, 1), torch.tensor([True, False])),  # type: ignore[arg-type]
        pi=torch.zeros(2, 1), q_pi=torch.zeros(2), q_data=torch.ones(2), max_action=1.0,
        action_l2=0.0)
    _, diagnostics = q_filtered_bc_actor_loss(DDPGHERBCConfig())(inputs)
    assert diagnostics["q_filter_pass_rate"].item() == 1.0  # its one demo row passes


def test_ddpg_her_bc_without_demonstrations_is_refused() -> None:
    import tasks
    from benchmark.methods.registry import get_method

    with pytest.raises(ValueError, match=r"^ddpg-her-bc needs demonstrations$"):
        get_method("ddpg-her-bc").train(lambda: tasks.make("Reach"), None, 100, 0)
