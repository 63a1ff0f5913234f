"""Prototypes of the performance levers, applied to a live agent without editing rdr/ (monkeypatching).

Each lever is a function agent -> None. docs/performance.md gives the equivalent diff of rdr/ for the ones
worth keeping; the benchmark measures them next to the unchanged code.
"""

from __future__ import annotations

import types

import numpy as np
import torch
from torch import Tensor, nn

from rdr.algos.base import ActorCritic
from rdr.buffer import Batch, ReplayBuffer
from rdr.config import AlgoConfig


def _replace_adam(agent: ActorCritic, **options) -> None:
    for name in ("actor_opt", "critic_opt"):
        old = getattr(agent, name)
        group = old.param_groups[0]
        setattr(agent, name, torch.optim.Adam(group["params"], lr=group["lr"], **options))


def fused_adam(agent: ActorCritic) -> None:
    """torch.optim.Adam(fused=True): one kernel per parameter tensor (CPU kernel since torch 2.4)."""
    _replace_adam(agent, fused=True)


def foreach_adam(agent: ActorCritic) -> None:
    """torch.optim.Adam(foreach=True): multi-tensor ops; torch's default only on CUDA."""
    _replace_adam(agent, foreach=True)


def plain_backward(agent: ActorCritic) -> None:
    """The actor step with loss.backward() (critic weight gradients computed and discarded) instead of
    autograd.grad(loss, actor_params): what base.py avoids, to measure what avoiding it is worth."""

    def update_actors(self: ActorCritic, batch: Batch) -> dict[str, Tensor]:
        obs = batch.obs[self.actor_batch]
        actions, phi = self.actors(obs)
        policy_loss = self.policy_loss(obs, actions).sum()
        loss = policy_loss
        logs = {"actor_loss": policy_loss.detach()}
        if self.beta > 0:
            rdr = self.rdr_loss(batch, phi).sum()
            loss = loss + self.beta * rdr
            logs["rdr_loss"] = rdr.detach()
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()  # the critics' .grad is cleared by critic_opt.zero_grad(set_to_none=True) next update
        self.actor_opt.step()
        return logs

    agent.update_actors = types.MethodType(update_actors, agent)


def compiled(agent: ActorCritic) -> None:
    """Opt-in torch.compile (inductor) of the two loss computations; autograd, Adam and the Polyak step stay
    eager. Inductor draws the smoothing noise with its own generator, so runs are not bit-identical to eager."""

    def critic_objective(batch: Batch) -> Tensor:
        with torch.no_grad():
            y = agent.critic_targets(batch)
        return agent.critic_loss(batch, y)

    def actor_objective(batch: Batch) -> tuple[Tensor, Tensor]:
        obs = batch.obs[agent.actor_batch]
        actions, phi = agent.actors(obs)
        policy_loss = agent.policy_loss(obs, actions).sum()
        loss = policy_loss + agent.beta * agent.rdr_loss(batch, phi).sum() if agent.beta > 0 else policy_loss
        return loss, policy_loss

    critic_fn = torch.compile(critic_objective, dynamic=False)
    actor_fn = torch.compile(actor_objective, dynamic=False)

    def update(self: ActorCritic, buffer: ReplayBuffer) -> dict[str, Tensor]:
        self.updates += 1
        batch = buffer.sample(self.n_batches, self.cfg.batch_size)
        critic_loss = critic_fn(batch)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        logs = {"critic_loss": critic_loss.detach()}
        if self.actor_update_due():
            loss, policy_loss = actor_fn(batch)
            for p, g in zip(self.actor_params, torch.autograd.grad(loss, self.actor_params)):
                p.grad = g
            self.actor_opt.step()
            logs["actor_loss"] = policy_loss.detach()
            self.update_targets()
        return logs

    agent.update = types.MethodType(update, agent)


def compiled_fused(agent: ActorCritic) -> None:
    fused_adam(agent)
    compiled(agent)


def fast_act(agent: ActorCritic) -> None:
    """act() with torch.from_numpy (no dtype-checking copy), inference_mode, and the noise added in place."""

    def act(self: ActorCritic, obs: np.ndarray, explore: bool) -> np.ndarray:
        with torch.inference_mode():
            obs_t = torch.from_numpy(np.asarray(obs, dtype=np.float32)).unsqueeze(0)
            actions, _ = self.actors(obs_t)
            action = self.select(obs_t, actions[:, 0]).numpy()
        if explore:
            bound = self.spec.max_action
            action = action + self.rng.normal(0.0, self.cfg.expl_noise * bound, size=action.shape)
            np.clip(action, -bound, bound, out=action)
        return action.astype(np.float32, copy=False)

    agent.act = types.MethodType(act, agent)


def cross_rolls(n: int, fn, *inputs: Tensor) -> list[Tensor]:
    """For s = 1..n-1, fn on the inputs rolled by s along the member axis, rolled back: row i of result s is
    member (i + s) mod n evaluated on minibatch i. Together: every off-diagonal (member, minibatch) pair once."""
    return [fn(*(x.roll(s, 0) for x in inputs)).roll(-s, 0) for s in range(1, n)]


def lean_darc(agent: ActorCritic) -> None:
    """DARC's update without the work whose result is discarded (same math, rounding order may differ):

    - critic loss: critic i with gradients on its own minibatch only ([N, B], per member); the other critics'
      values on minibatch i, which the regulariser detaches anyway, under no_grad and only off the diagonal.
      Now: every critic on every minibatch with gradients, then the diagonal: the backward runs over N x K x B rows.
    - RDR cross term (paired layout): actor k on minibatch i for k != i only, under no_grad; now every actor on
      every minibatch, the diagonal subtracted again."""

    def critic_loss(self: ActorCritic, batch: Batch, y: Tensor) -> Tensor:
        n = self.n_critics
        q = self.critics(batch.obs, batch.act)  # [N, B]: critic i on minibatch i
        td = ((q - y) ** 2).mean(dim=-1)
        with torch.no_grad():
            others = cross_rolls(n, self.critics, batch.obs, batch.act)  # Q_{i+s} on minibatch i
        reg = sum(((q - o) ** 2).mean(dim=-1) for o in others) / (n - 1)
        return (td + self.cfg.reg * reg).sum()

    def rdr_loss(self: ActorCritic, batch: Batch, phi: Tensor) -> Tensor:
        with torch.no_grad():
            others = sum(cross_rolls(self.n_actors, lambda o: self.actors(o)[1], batch.obs[self.actor_batch]))
        return (phi * others).sum(dim=-1).mean(dim=-1)

    agent.critic_loss = types.MethodType(critic_loss, agent)
    if agent.n_batches == agent.n_actors:
        agent.rdr_loss = types.MethodType(rdr_loss, agent)


def lean_darc_fused(agent: ActorCritic) -> None:
    fused_adam(agent)
    lean_darc(agent)


LEVERS = {"fused": fused_adam, "foreach": foreach_adam, "backward": plain_backward, "compiled": compiled,
          "compiled+fused": compiled_fused, "lean": lean_darc, "lean+fused": lean_darc_fused, "fast_act": fast_act}


# ----- the scaling probe: N independent actor-critic pairs, batched against a loop of nn.Modules ------------
class IndependentPairs(ActorCritic):
    """N independent (actor i, critic i, minibatch i) pairs, every pair updated every step (policy_freq 1),
    each with its own target actor and target critic: the project's batched ensembles, Adam and update
    schedule (ActorCritic.update) without any cross-pair term. Not registered (no `name`)."""

    paired = True
    max_actors = None

    def critic_targets(self, batch: Batch) -> Tensor:
        actions, _ = self.actor_target(batch.next_obs)  # [N, B, A], pair i on minibatch i
        actions = self.clip_action(actions + self.smoothing_noise(actions))
        q = self.critic_target(batch.next_obs, actions)  # [N, B]
        return batch.rew + self.cfg.gamma * batch.not_done * q


def mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])


class LoopPairs:
    """The same N pairs as separate nn.Modules, each with its own Adams, updated one after another in Python:
    what a per-actor loop over plain modules costs. Same math and FLOPs as `IndependentPairs`."""

    def __init__(self, n: int, obs_dim: int, act_dim: int, hidden: list[int], max_action: Tensor,
                 cfg: AlgoConfig, fused: bool = False) -> None:
        import copy

        self.n, self.cfg, self.max_action = n, cfg, max_action
        self.actors = [mlp([obs_dim, *hidden, act_dim]) for _ in range(n)]
        self.critics = [mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(n)]
        self.actor_targets = [copy.deepcopy(a).requires_grad_(False) for a in self.actors]
        self.critic_targets = [copy.deepcopy(c).requires_grad_(False) for c in self.critics]
        opt = {"fused": True} if fused else {}
        self.actor_opts = [torch.optim.Adam(a.parameters(), lr=cfg.actor_lr, **opt) for a in self.actors]
        self.critic_opts = [torch.optim.Adam(c.parameters(), lr=cfg.critic_lr, **opt) for c in self.critics]

    def update(self, buffer: ReplayBuffer) -> None:
        c, bound = self.cfg, self.max_action
        batch = buffer.sample(self.n, c.batch_size)  # one [N, B] draw, as the batched version
        for i in range(self.n):
            obs, act, nxt = batch.obs[i], batch.act[i], batch.next_obs[i]
            with torch.no_grad():
                a2 = bound * torch.tanh(self.actor_targets[i](nxt))
                noise = (torch.randn_like(a2) * c.policy_noise * bound).clamp(-c.noise_clip * bound,
                                                                              c.noise_clip * bound)
                a2 = torch.max(torch.min(a2 + noise, bound), -bound)
                y = batch.rew[i] + c.gamma * batch.not_done[i] * self.critic_targets[i](torch.cat([nxt, a2], -1))[:, 0]
            q = self.critics[i](torch.cat([obs, act], -1))[:, 0]
            loss = ((q - y) ** 2).mean()
            self.critic_opts[i].zero_grad(set_to_none=True)
            loss.backward()
            self.critic_opts[i].step()
            params = list(self.actors[i].parameters())
            pi = bound * torch.tanh(self.actors[i](obs))
            actor_loss = -self.critics[i](torch.cat([obs, pi], -1)).mean()
            for p, g in zip(params, torch.autograd.grad(actor_loss, params)):
                p.grad = g
            self.actor_opts[i].step()
            with torch.no_grad():
                torch._foreach_lerp_(list(self.critic_targets[i].parameters()), list(self.critics[i].parameters()),
                                     c.tau)
                torch._foreach_lerp_(list(self.actor_targets[i].parameters()), params, c.tau)
