"""K seeds of one configuration trained in one process, their updates stacked.

The update step is small matrices (batch 256, width 256) whose time on a CPU core goes
mostly to operator dispatch and memory traffic, not arithmetic. Training the K seeds of a
study cell side by side and doing their critic/actor updates as one computation on
``[K, B, width]`` tensors (batched matmuls) pays the dispatch once for K seeds.

How it stays out of the methods' way: each seed's run is the ordinary single-seed code
(its ``train`` loop, envs, replay, RNGs, discriminator, checkpoints and run directory),
run in its own thread inside :func:`joined`. Its agent's ``train_step`` prepares its batch
(inputs, the method's reward) as usual and then hands it to the :class:`StackedUpdates`
group, which waits until every seed still training has handed one in, and does all of
them at once: each network's K weight sets are stacked (``torch.stack``, so gradients flow
back to every seed's own parameters), the forward and backward passes run batched, and
each seed's own Adam optimiser takes its step. A seed's numbers do not depend on the other
seeds: a batched matmul computes each slice as the plain matmul does (checked bit for bit
by ``tests/benchmark/test_stacked.py``, which compares whole K-seed runs with single-seed
runs), and nothing else mixes the slices.

A seed that finishes (or fails) leaves the group; the others go on without it, so seeds
resumed from different checkpoints can share a group too.
"""

from __future__ import annotations

import contextlib
import contextvars
import threading
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F  # noqa: N812 - the usual alias

if TYPE_CHECKING:
    from benchmark.core.ddpg import ActorLoss, DDPGAgent, TorchBatch
    from benchmark.core.networks import MLP


def stacked_mlp(mlps: Sequence[MLP], x: torch.Tensor, frozen: bool = False) -> torch.Tensor:
    """The K networks ``mlps`` (one architecture) on their own inputs ``x`` [K, B, in]:
    [K, B, out], as ``mlps[k](x[k])`` computes it (ReLU between layers)."""
    layers = len(mlps[0].layers)
    for i in range(layers):
        weights = [m.layers[i].weight for m in mlps]
        biases = [m.layers[i].bias for m in mlps]
        if frozen:
            weights = [w.detach() for w in weights]
            biases = [b.detach() for b in biases]
        if weights[0].shape[0] == 1:
            # A one-output layer (the critic's last) is a matrix-vector product, which the
            # plain path computes with another kernel than a batched matmul's; per seed it
            # stays bit-identical, and it is the smallest product of the network.
            x = torch.stack([F.linear(x[k], w, b)
                             for k, (w, b) in enumerate(zip(weights, biases, strict=True))])
        else:
            weight = torch.stack(weights)  # [K, out, in]
            bias = torch.stack(biases)  # [K, out]
            x = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))
        if i < layers - 1:
            x = F.relu(x, inplace=True)
    return x


class _Submission:
    """One seed's prepared update, waiting for its round."""

    def __init__(self, agent: DDPGAgent, batch: TorchBatch, reward: torch.Tensor,
                 actor_loss: ActorLoss | None, target_max: float | None) -> None:
        self.agent = agent
        self.batch = batch
        self.reward = reward
        self.actor_loss = actor_loss
        self.target_max = target_max
        self.diagnostics: dict[str, float] | None = None


class StackedUpdates:
    """The update rounds of the seeds training together (see the module docstring)."""

    def __init__(self) -> None:
        self._lock = threading.Condition()
        self._members: set[int] = set()
        self._pending: dict[int, _Submission] = {}
        self._round = 0
        self._error: BaseException | None = None
        self.rounds = 0
        """Stacked update rounds done (diagnostic: rounds x seeds = updates)."""

    # ----- membership ------------------------------------------------------------------------
    def join(self) -> None:
        """The calling thread's seed takes part in the rounds from now on."""
        with self._lock:
            self._members.add(threading.get_ident())

    def leave(self) -> None:
        """The calling thread's seed is finished; rounds no longer wait for it."""
        with self._lock:
            self._members.discard(threading.get_ident())
            self._run_round_if_complete()
            self._lock.notify_all()

    # ----- one update ------------------------------------------------------------------------
    def train_step(self, agent: DDPGAgent, batch: TorchBatch, reward: torch.Tensor,
                   actor_loss: ActorLoss | None,
                   target_max: float | None) -> dict[str, float]:
        """Hand in one seed's prepared update; returns its diagnostics once its round ran
        (as ``DDPGAgent.train_step`` would)."""
        submission = _Submission(agent, batch, reward, actor_loss, target_max)
        me = threading.get_ident()
        with self._lock:
            if me not in self._members:
                raise RuntimeError("train_step of a stacked agent outside its group's threads")
            if me in self._pending:
                raise RuntimeError("a seed handed in two updates for one round")
            my_round = self._round
            self._pending[me] = submission
            self._run_round_if_complete()
            while self._round == my_round and self._error is None:
                self._lock.wait()
            if self._error is not None:
                raise RuntimeError("a stacked update round failed") from self._error
        assert submission.diagnostics is not None
        return submission.diagnostics

    def _run_round_if_complete(self) -> None:
        """With the lock held: run the round once every member has handed in."""
        if not self._pending or not self._members.issubset(self._pending):
            return
        submissions = [self._pending[key] for key in sorted(self._pending)]
        try:
            update(submissions)
        except BaseException as error:
            self._error = error
            raise
        finally:
            self._pending.clear()
            self._round += 1
            self.rounds += 1
            self._lock.notify_all()


def update(submissions: Sequence[_Submission]) -> None:
    """One critic and one actor Adam step for each submission's agent, computed stacked;
    each submission's ``diagnostics`` are set (what ``DDPGAgent.train_step`` returns)."""
    from benchmark.core.ddpg import ActorLossInputs, default_actor_loss, td_target

    agents = [s.agent for s in submissions]
    config = agents[0].config
    dims = agents[0].dims
    shapes = {tuple(s.batch.obs_goal.shape) for s in submissions}
    if len(shapes) != 1:
        raise ValueError(f"stacked seeds need batches of one shape; got {sorted(shapes)}")
    obs_goal = torch.stack([s.batch.obs_goal for s in submissions])
    next_obs_goal = torch.stack([s.batch.next_obs_goal for s in submissions])
    action = torch.stack([s.batch.action for s in submissions]) / dims.max_action
    with torch.no_grad():
        next_action = dims.max_action * torch.tanh(
            stacked_mlp([a.actor_target.body for a in agents], next_obs_goal))
        next_q = stacked_mlp([a.critic_target.body for a in agents],
                             torch.cat([next_obs_goal, next_action / dims.max_action], -1))
        next_q = next_q.squeeze(-1)
        targets = [td_target(s.reward, next_q[k], config.gamma, config.clip_return,
                             config.clip_positive_returns, s.target_max)
                   for k, s in enumerate(submissions)]
    critics = [a.critic.body for a in agents]
    q_data = stacked_mlp(critics, torch.cat([obs_goal, action], -1)).squeeze(-1)
    pi = dims.max_action * torch.tanh(stacked_mlp([a.actor.body for a in agents], obs_goal))
    q_pi = stacked_mlp(critics, torch.cat([obs_goal, pi / dims.max_action], -1),
                       frozen=True).squeeze(-1)
    total = q_data.new_zeros(())
    losses = []
    for k, s in enumerate(submissions):
        critic_loss = (q_data[k] - targets[k]).square().mean()
        inputs = ActorLossInputs(batch=s.batch, pi=pi[k], q_pi=q_pi[k],
                                 q_data=q_data[k].detach(), max_action=dims.max_action,
                                 action_l2=config.action_l2)
        pi_loss, extra = (s.actor_loss or default_actor_loss)(inputs)
        total = total + critic_loss + pi_loss
        losses.append((critic_loss, pi_loss, extra))
    for agent in agents:
        agent.critic_optimizer.zero_grad(set_to_none=True)
        agent.actor_optimizer.zero_grad(set_to_none=True)
    total.backward()
    for k, (s, agent) in enumerate(zip(submissions, agents, strict=True)):
        agent.critic_optimizer.step()
        agent.actor_optimizer.step()
        agent.updates += 1
        critic_loss, pi_loss, extra = losses[k]
        diagnostics = {"critic_loss": critic_loss, "actor_loss": pi_loss,
                       "q_mean": q_data[k].detach().mean(), "target_mean": targets[k].mean(),
                       "reward_mean": s.reward.detach().mean(), **extra}
        s.diagnostics = {name: float(value.detach()) for name, value in diagnostics.items()}


# ----- the group of the calling thread --------------------------------------------------------
_CURRENT: contextvars.ContextVar[StackedUpdates | None] = contextvars.ContextVar(
    "railbench_stacked_updates", default=None)


def current_group() -> StackedUpdates | None:
    """The group the calling thread's training joined (None: plain single-seed updates)."""
    return _CURRENT.get()


@contextlib.contextmanager
def joined(group: StackedUpdates) -> Iterator[None]:
    """Within this block, agents created by the calling thread stack their updates with
    ``group``'s other seeds; leaving it (return or error) leaves the group."""
    token = _CURRENT.set(group)
    group.join()
    try:
        yield
    finally:
        group.leave()
        _CURRENT.reset(token)
