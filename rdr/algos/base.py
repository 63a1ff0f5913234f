"""The shared base of every algorithm: what the training loop calls, and the TD3-family update.

`Agent` is the loop's whole view of an algorithm (act, update, on_episode_end, eval_act, state, and its
`diagnostics`: what the recorders read of its actors, an interface of its own, `Diagnostics`).
`ActorCritic` holds actor and critic ensembles, their targets and optimisers, and one update schedule;
an algorithm overrides only the hooks its paper changes:

- `select`: which of the N actors' actions is taken (acting and evaluation);
- `combine`: how per-actor next-state values become the bootstrap value (the critic target);
- `critic_loss`, `policy_loss`: the losses, per critic and per actor.

Two layouts cover the double-actor family. *Shared* (TD3): one minibatch, two critics, the actors use
critic 0. *Paired* (DARC, TDDR, ...): actor i, critic i and minibatch i form pair i, and the N minibatches
are drawn as one [N, B] index tensor and updated as one batched step.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from rdr.config.schema import AlgoConfig
from rdr.learning.nets import ActorEnsemble, CriticEnsemble, adam, off_diagonal, soft_update
from rdr.learning.regularizer import distinguishability, diversity_metrics, unit_metrics
from rdr.storage.buffer import Batch, ReplayBuffer


@dataclass(frozen=True)
class EnvSpec:
    obs_dim: int
    act_dim: int
    max_action: np.ndarray  # per-dimension bound of a symmetric Box


REGISTRY: dict[str, type[Agent]] = {}


class Diagnostics(ABC):
    """What the loop's recorders read of a method's actors besides acting: phi and the hidden layers (the
    diversity metrics), each actor's own action (per-actor scores, trajectories) and its critic's value of it.
    An interface of its own, so a method that wraps another hands on the wrapped one's in one attribute."""

    device: torch.device

    @abstractmethod
    def actor_outputs(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Every actor's deterministic action [N, B, A] and representation phi [N, B, D]."""

    @abstractmethod
    def actor_layers(self, obs: Tensor) -> list[Tensor]:
        """Every actor's hidden activations, one [N, B, H_l] per layer, first to last (the last is phi)."""

    @abstractmethod
    def actor_values(self, obs: Tensor) -> Tensor:
        """[N, B]: actor i's deterministic action at each state, valued by the critic that judges actor i (what
        its own policy loss maximises, unless the method says otherwise). How the analysis picks "the best
        actor by its critic" without looking at any test return."""

    def diversity(self, obs: Tensor) -> dict[str, float]:
        with torch.no_grad():
            return {**diversity_metrics(*self.actor_outputs(obs)), **unit_metrics(self.actor_layers(obs))}


class Agent(ABC):
    """What the training loop sees of an algorithm."""

    name: ClassVar[str]
    config_class: ClassVar[type[AlgoConfig]]
    min_actors: ClassVar[int] = 1
    max_actors: ClassVar[int | None] = 1
    compilable: ClassVar[bool] = False  # whether `compile=true` (torch.compile of the update) is supported

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "name" in cls.__dict__:  # concrete algorithms name themselves; shared bases do not
            if cls.name in REGISTRY:
                raise RuntimeError(f"two algorithms are named {cls.name!r}")
            REGISTRY[cls.name] = cls

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, n_actors: int, beta: float, device: torch.device,
                 seed: int) -> None:
        """The one constructor of every agent; a shared base builds its parts in `build`, a method adds its own
        in `setup`, in that order (which fixes the order of the random draws that initialise them)."""
        self.spec, self.cfg, self.n_actors, self.beta, self.device = spec, cfg, n_actors, beta, device
        self.seed = seed
        self.max_action = torch.as_tensor(spec.max_action, dtype=torch.float32, device=device)
        self.rng = np.random.default_rng(seed)  # exploration noise; torch's global RNG drives the rest
        self.build()
        self.setup()

    def build(self) -> None:
        """The parts a shared base (ActorCritic) gives all its methods: networks, targets, optimisers."""

    def setup(self) -> None:
        """The attributes one method adds, after the base's parts exist. The config passed validation."""

    @classmethod
    def accepted_actors(cls) -> str:
        if cls.max_actors == cls.min_actors:
            return f"exactly {cls.min_actors}"
        return f"{cls.min_actors} or more" if cls.max_actors is None else f"{cls.min_actors} to {cls.max_actors}"

    @classmethod
    def accepts(cls, n_actors: int) -> bool:
        return n_actors >= cls.min_actors and (cls.max_actors is None or n_actors <= cls.max_actors)

    @abstractmethod
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """The behaviour action (explore=True) or the evaluation action (explore=False)."""

    def eval_act(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs, explore=False)

    def compile(self, backend: str = "inductor") -> None:
        """torch.compile the update; only algorithms with `compilable = True` implement it."""
        raise NotImplementedError(f"{self.name} does not support compile=true")

    @abstractmethod
    def update(self, buffer: ReplayBuffer) -> dict[str, Tensor]:
        """One train() call of the reference, after each env step past the random start steps."""

    def on_episode_end(self, episode_return: float) -> None:
        """Hook for methods that switch actors per episode or evaluate a population."""

    @property
    @abstractmethod
    def diagnostics(self) -> Diagnostics:
        """What the recorders read of its actors: the agent itself where it holds them (ActorCritic, CEM-RL); a
        method that wraps another hands on the other's (SER-DA)."""

    @abstractmethod
    def state_dict(self) -> dict: ...

    @abstractmethod
    def load_state_dict(self, state: dict) -> None: ...


class ActorCritic(Agent, Diagnostics):
    """Deterministic actors with twin or paired critics: TD3 and the double-actor methods."""

    paired: ClassVar[bool] = False
    uses_actor_target: ClassVar[bool] = True
    compilable = True

    def build(self) -> None:
        spec, cfg, n_actors, device = self.spec, self.cfg, self.n_actors, self.device
        self.n_critics = n_actors if self.paired else 2
        self.n_batches = n_actors if self.paired else 1
        self.actors = self.build_actors().to(device)
        self.critics = CriticEnsemble(self.n_critics, spec.obs_dim, spec.act_dim, cfg.hidden).to(device)
        self.actor_target = copy.deepcopy(self.actors) if self.uses_actor_target else None
        self.critic_target = copy.deepcopy(self.critics)
        for net in (self.actor_target, self.critic_target):
            if net is not None:
                net.requires_grad_(False)
        # Adam is elementwise, so one Adam over stacked parameters is N independent Adams.
        self.actor_opt = adam(self.actors.parameters(), cfg.actor_lr)
        self.critic_opt = adam(self.critics.parameters(), cfg.critic_lr)
        self.actor_params = list(self.actors.parameters())
        self.updates = 0
        # Which minibatch each critic and each actor trains on, and which critic scores each actor.
        own = torch.arange(n_actors, device=device)
        zeros = torch.zeros(n_actors, dtype=torch.long, device=device)
        self.critic_batch = own if self.paired else torch.zeros(2, dtype=torch.long, device=device)
        self.actor_batch = own if self.paired else zeros
        self.actor_critic = slice(None) if self.paired else slice(0, 1)

    def build_actors(self) -> nn.Module:
        return ActorEnsemble(self.n_actors, self.spec.obs_dim, self.spec.act_dim, self.cfg.hidden,
                             self.max_action)

    # ----- acting -------------------------------------------------------------------------------------
    def select(self, obs: Tensor, actions: Tensor) -> Tensor:
        """The action taken, given every actor's action [N, A] at one state obs [1, O]."""
        if self.n_actors == 1:
            return actions[0]
        # Each actor scored by its own critic; argmax returns the first maximum, so ties go to actor 1.
        q = self.critics(obs.expand(self.n_actors, -1).unsqueeze(1), actions.unsqueeze(1))
        return actions[q.squeeze(1).argmax()]

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            actions, _ = self.actors(obs_t)
            action = self.select(obs_t, actions[:, 0]).cpu().numpy()
        if explore:
            bound = self.spec.max_action
            noise = self.rng.normal(0.0, self.cfg.expl_noise * bound, size=action.shape)
            action = np.clip(action + noise, -bound, bound)
        return action.astype(np.float32)

    @property
    def diagnostics(self) -> Diagnostics:
        return self

    def actor_outputs(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        return self.actors(obs)

    def actor_layers(self, obs: Tensor) -> list[Tensor]:
        return self.actors.hidden(obs)

    def actor_values(self, obs: Tensor) -> Tensor:
        """Q(s, mu_i(s)) under the critic of actor i's policy loss: its own (paired), critic 0 (TD3)."""
        actions, _ = self.actors(obs)
        return self.critics(obs.expand(self.n_actors, -1, -1), actions, self.actor_critic)

    # ----- the critic target ----------------------------------------------------------------------------
    def smoothing_noise(self, like: Tensor) -> Tensor:
        sigma = self.cfg.policy_noise * self.max_action
        clip = self.cfg.noise_clip * self.max_action
        return torch.max(torch.min(torch.randn_like(like) * sigma, clip), -clip)

    def clip_action(self, action: Tensor) -> Tensor:
        return torch.max(torch.min(action, self.max_action), -self.max_action)

    def target_actions(self, next_obs: Tensor) -> Tensor:
        """Every target actor's smoothed action on each minibatch's next states: [N, K, B, A].

        One noise draw per transition is shared by all target actors (DARC, TDDR reference code)."""
        k, b, _ = next_obs.shape
        flat = next_obs.reshape(k * b, -1)
        actions, _ = self.actor_target(flat)  # [N, K*B, A]
        noise = self.smoothing_noise(actions[0])
        return self.clip_action(actions + noise).reshape(self.n_actors, k, b, -1)

    def next_values(self, batch: Batch) -> Tensor:
        """Per-actor clipped double-Q value on each minibatch: min over the target critics, [N, K, B]."""
        actions = self.target_actions(batch.next_obs)
        n, k, b, a = actions.shape
        obs = batch.next_obs.unsqueeze(0).expand(n, -1, -1, -1).reshape(n * k * b, -1)
        q = self.critic_target(obs, actions.reshape(n * k * b, a))  # [M, N*K*B]
        return q.min(dim=0).values.reshape(n, k, b)

    def combine(self, values: Tensor, batch: Batch) -> Tensor:
        """Bootstrap value [K, B] from per-actor values [N, K, B]. TD3: the single actor's."""
        return values[0]

    def critic_targets(self, batch: Batch) -> Tensor:
        """y [K, B] for each minibatch, computed without gradients."""
        v = self.combine(self.next_values(batch), batch)
        return batch.rew + self.cfg.gamma * batch.not_done * v

    # ----- losses ------------------------------------------------------------------------------------------
    def critic_loss(self, batch: Batch, y: Tensor) -> Tensor:
        """Sum over critics of the MSE of critic m on its minibatch."""
        q = self.critics(batch.obs[self.critic_batch], batch.act[self.critic_batch])
        return ((q - y[self.critic_batch]) ** 2).mean(dim=-1).sum()

    def policy_loss(self, obs: Tensor, actions: Tensor) -> Tensor:
        """Each actor's original loss [N]: -mean Q(s, mu_i(s)) under the critic that scores actor i."""
        return -self.critics(obs, actions, self.actor_critic).mean(dim=-1)

    def rdr_loss(self, batch: Batch, phi: Tensor) -> Tensor:
        """L_i for every actor [N], on the states of actor i's minibatch."""
        if self.n_batches == 1:
            return distinguishability(phi, partner_gradient=self.partner_gradient)
        with torch.no_grad():  # actor k on minibatch i, k != i only: the diagonal is phi itself
            others = sum(off_diagonal(self.n_actors, lambda obs: self.actors(obs)[1], batch.obs))
        return distinguishability(phi, others)

    # ----- the update ----------------------------------------------------------------------------------
    def actor_update_due(self) -> bool:
        return self.updates % self.cfg.policy_freq == 0

    def critic_objective(self, batch: Batch) -> Tensor:
        """The summed critic loss against targets computed without gradients."""
        with torch.no_grad():
            y = self.critic_targets(batch)
        return self.critic_loss(batch, y)

    @property
    def partner_gradient(self) -> bool:
        """Whether the partners' phi_k in L_i carry gradient; only CCEP offers it (`algo.partner_gradient`)."""
        return False

    @property
    def rdr_weight(self) -> float:
        """The weight of sum_i L_i in the summed actor loss. beta, when `policy_loss` returns each actor's
        loss unscaled; a method whose policy loss carries a factor w per actor returns w * beta, so that
        each actor's loss is w (L_o,i + beta L_i) and one beta means the same in every method."""
        return self.beta

    def actor_objective(self, batch: Batch) -> tuple[Tensor, dict[str, Tensor]]:
        """The actors' summed loss (policy loss + beta * RDR) and its logged parts."""
        obs = batch.obs[self.actor_batch]
        actions, phi = self.actors(obs)
        policy_loss = self.policy_loss(obs, actions).sum()
        loss = policy_loss
        logs = {"actor_loss": policy_loss.detach()}
        if self.beta > 0:  # beta = 0 never calls the regulariser: the run is the base algorithm, exactly
            rdr = self.rdr_loss(batch, phi).sum()
            loss = loss + self.rdr_weight * rdr
            logs["rdr_loss"] = rdr.detach()
        return loss, logs

    def compile(self, backend: str = "inductor") -> None:
        """Opt-in (`compile=true`): torch.compile the two objectives; autograd, Adam and the Polyak step stay
        eager. Inductor draws the smoothing noise with its own generator, so a compiled run is deterministic
        per seed but not equal to the eager run (docs/performance.md)."""
        self.critic_objective = torch.compile(self.critic_objective, backend=backend, dynamic=False)
        self.actor_objective = torch.compile(self.actor_objective, backend=backend, dynamic=False)

    def update(self, buffer: ReplayBuffer) -> dict[str, Tensor]:
        self.updates += 1
        batch = buffer.sample(self.n_batches, self.cfg.batch_size)
        critic_loss = self.critic_objective(batch)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        logs = {"critic_loss": critic_loss.detach()}
        if self.actor_update_due():
            logs.update(self.update_actors(batch))
            self.update_targets()
        return logs

    def update_actors(self, batch: Batch) -> dict[str, Tensor]:
        loss, logs = self.actor_objective(batch)
        # Gradients for the actors only: the critics' weight gradients would be computed and thrown away.
        grads = torch.autograd.grad(loss, self.actor_params)
        for p, g in zip(self.actor_params, grads):
            p.grad = g
        self.actor_opt.step()
        return logs

    def update_targets(self) -> None:
        soft_update(self.critic_target, self.critics, self.cfg.tau)
        if self.actor_target is not None:
            soft_update(self.actor_target, self.actors, self.cfg.tau)

    # ----- state ---------------------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        parts = {"actors": self.actors, "critics": self.critics, "critic_target": self.critic_target,
                 "actor_opt": self.actor_opt, "critic_opt": self.critic_opt}
        if self.actor_target is not None:
            parts["actor_target"] = self.actor_target
        return parts

    def state_dict(self) -> dict:
        state = {name: part.state_dict() for name, part in self.modules().items()}
        state["updates"] = self.updates
        state["rng"] = self.rng.bit_generator.state
        return state

    def load_state_dict(self, state: dict) -> None:
        for name, part in self.modules().items():
            part.load_state_dict(state[name])
        self.updates = int(state["updates"])
        self.rng.bit_generator.state = state["rng"]
