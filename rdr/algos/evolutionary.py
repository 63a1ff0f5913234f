"""CMAES and CEPG: the CEM-RL generation loop (Pourchot & Sigaud, ICLR 2019, arXiv 1810.01222;
apourchot/CEM-RL @ 1a45822, es_grad.py) over two population strategies of rdr.learning.population.

One implementation, `CEMRL`; the two registrations differ only in the search distribution:
CMAES = separable CMA-ES (the repo's `sepCMAES`), CEPG = separable CEM (`sepCEM`, i.e. CEM-RL itself; the
RDR paper's CEPG has no public source, spec section 5). A generation, driven by the loop's hooks:

1. ask: N individuals (stacked in one `ActorEnsemble`, the population);
2. each of the first n_grad in turn, from its sampled parameters with a fresh Adam: prev_steps // n_grad
   steps of the shared twin critic, then prev_steps actor steps, each followed by a Polyak step of that
   actor's target (no delay), where prev_steps = env steps of the previous generation (0 for the first);
3. one deterministic episode per individual, in order; every step enters the buffer and the budget
   (the loop counts them); fitness = the episode's return;
4. tell the post-gradient parameters with their fitness; the evaluation policy is the distribution mean.

Steps 4, 1 and 2 of the next generation run in `on_episode_end` after the generation's last episode.
RDR: actor i's loss gets beta * L_i against every other individual at its current parameters (already
moved ones updated, the rest as sampled), detached, on actor i's batch (spec 4.4).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from rdr.algos.base import ActorCritic, Agent, Diagnostics
from rdr.config.schema import AlgoConfig, Check, at_least, positive, within
from rdr.learning.nets import ActorEnsemble, adam, soft_update
from rdr.learning.population import make_strategy
from rdr.learning.regularizer import distinguishability
from rdr.storage.buffer import Batch, ReplayBuffer


@dataclass
class SepCEMParams:
    """rdr.learning.population.SepCEM's settings; CEM-RL's defaults (sigma_init is a variance)."""

    sigma_init: float = 1e-3
    damp: float = 1e-3
    damp_limit: float = 1e-5
    damp_tau: float = 0.95
    elitism: bool = False
    antithetic: bool = True

    def checks(self) -> dict[str, Check]:
        return {"sigma_init": positive(self.sigma_init), "damp": at_least(self.damp, 0),
                "damp_limit": at_least(self.damp_limit, 0), "damp_tau": within(self.damp_tau, 0, 1)}


@dataclass
class SepCMAESParams:
    """rdr.learning.population.SepCMAES's settings: C_init = CEM-RL's variance 1e-3, sigma = 1 (spec 4.2)."""

    sigma_init: float = 1e-3
    step_size_init: float = 1.0
    antithetic: bool = True

    def checks(self) -> dict[str, Check]:
        return {"sigma_init": positive(self.sigma_init), "step_size_init": positive(self.step_size_init)}


@dataclass
class CEMRLConfig(AlgoConfig):
    default_actors: int = 10  # the population size
    n_grad: int | None = None  # individuals moved by gradient steps each generation; None = half

    def checks(self, n_actors: int) -> dict[str, Check]:
        """Also the strategy's settings, `es` in each subclass (es.sigma_init, ...)."""
        n_grad = Check(self.n_grad is None or 1 <= self.n_grad <= n_actors,
                       f"must lie in [1, {n_actors}] (n_actors), or null")
        strategy = {f"es.{key}": check for key, check in self.es.checks().items()}
        return {**super().checks(n_actors), "n_grad": n_grad, **strategy}


@dataclass
class CMAESConfig(CEMRLConfig):
    es: SepCMAESParams = field(default_factory=SepCMAESParams)


@dataclass
class CEPGConfig(CEMRLConfig):
    es: SepCEMParams = field(default_factory=SepCEMParams)


def parameter_vectors(ensemble: nn.Module) -> Tensor:
    """Every member's parameters as one row: [N, dim] (member n's vector is cat_p p[n].flatten())."""
    return torch.cat([p.detach().reshape(p.shape[0], -1) for p in ensemble.parameters()], dim=1)


def load_vectors(ensemble: nn.Module, vectors: Tensor) -> None:
    """The inverse of `parameter_vectors`: vectors [N, dim] into the stacked weights, one copy per tensor."""
    with torch.no_grad():
        offset = 0
        for p in ensemble.parameters():
            size = p[0].numel()
            p.copy_(vectors[:, offset : offset + size].reshape(p.shape))
            offset += size


class GradientLearner(ActorCritic):
    """CEM-RL's TD3 part: the shared twin critic, and one actor into which each gradient individual is
    loaded in turn. Targets, critic loss and actor loss are the base's (TD3); RDR compares the loaded
    actor with the rest of the population."""

    population: ActorEnsemble  # the population whose members it trains in turn: CEMRL's, set by CEMRL

    def setup(self) -> None:
        self.slot = 0

    def load(self, slot: int) -> None:
        """Individual `slot` into the actor and its target, with a fresh Adam (as the reference)."""
        self.slot = slot
        with torch.no_grad():
            for net in (self.actors, self.actor_target):
                for mine, theirs in zip(net.parameters(), self.population.parameters()):
                    mine.copy_(theirs[slot : slot + 1])
        self.actor_opt = adam(self.actor_params, self.cfg.actor_lr)

    def store(self) -> None:
        """The trained actor back into its population slot."""
        with torch.no_grad():
            for mine, theirs in zip(self.actors.parameters(), self.population.parameters()):
                theirs[self.slot : self.slot + 1].copy_(mine)

    def critic_step(self, buffer: ReplayBuffer) -> Tensor:
        batch = buffer.sample(1, self.cfg.batch_size)
        with torch.no_grad():
            y = self.critic_targets(batch)  # target actions from the loaded actor's target (TD3)
        loss = self.critic_loss(batch, y)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        soft_update(self.critic_target, self.critics, self.cfg.tau)
        return loss.detach()

    def actor_step(self, buffer: ReplayBuffer) -> dict[str, Tensor]:
        logs = self.update_actors(buffer.sample(1, self.cfg.batch_size))
        soft_update(self.actor_target, self.actors, self.cfg.tau)
        return logs

    def rdr_loss(self, batch: Batch, phi: Tensor) -> Tensor:
        """L for the loaded actor [1], against all other individuals on its batch (one batched forward)."""
        with torch.no_grad():
            _, others = self.population(batch.obs[0])  # [N, B, D]; the slot's own row is replaced below
        phi = torch.cat([others[: self.slot], phi, others[self.slot + 1 :]])
        return distinguishability(phi)[self.slot : self.slot + 1]


class CEMRL(Agent, Diagnostics):
    """The CEM-RL loop over a population strategy named by `strategy` (see the module docstring)."""

    strategy: ClassVar[str]
    min_actors = 2
    max_actors = None

    def setup(self) -> None:
        spec, cfg, n_actors, device, seed = self.spec, self.cfg, self.n_actors, self.device, self.seed
        self.n_grad = n_actors // 2 if cfg.n_grad is None else cfg.n_grad
        self.population = ActorEnsemble(n_actors, spec.obs_dim, spec.act_dim, cfg.hidden, self.max_action)
        self.population.to(device).requires_grad_(False)
        self.mean_actor = ActorEnsemble(1, spec.obs_dim, spec.act_dim, cfg.hidden, self.max_action)
        self.mean_actor.to(device).requires_grad_(False)
        self.learner = GradientLearner(spec, cfg, 1, self.beta, device, seed)
        self.learner.population = self.population
        init = parameter_vectors(self.population)[0]  # the mean starts at one freshly initialised actor
        self.es = make_strategy(self.strategy, init.numel(), init.cpu().double().numpy(), pop_size=n_actors,
                                seed=seed, **asdict(cfg.es))
        self.fitness: list[float] = []  # of the individuals evaluated so far this generation, in order
        self.episode_acts = 0  # steps the current individual took in the running episode
        self.gen_steps = 0  # env steps of this generation's rollouts
        self.prev_steps = 0  # ... of the previous generation: this generation's gradient steps
        self.logs: dict[str, Tensor] = {}
        self.buffer: ReplayBuffer | None = None
        self.load_mean()
        self.ask()

    # ----- the generation --------------------------------------------------------------------------------
    def ask(self) -> None:
        load_vectors(self.population, torch.as_tensor(self.es.ask(), dtype=torch.float32, device=self.device))

    def load_mean(self) -> None:
        load_vectors(self.mean_actor, torch.as_tensor(self.es.mean, dtype=torch.float32, device=self.device)[None])

    def on_episode_end(self, episode_return: float) -> None:
        if self.episode_acts == 0:  # an episode of the loop's random start steps: no individual acted
            return
        self.episode_acts = 0
        self.fitness.append(episode_return)
        if len(self.fitness) == self.n_actors:
            self.next_generation()

    def next_generation(self) -> None:
        """tell this generation; ask the next one and give its first n_grad individuals gradient steps."""
        fitness = np.asarray(self.fitness)
        self.es.tell(parameter_vectors(self.population).cpu().double().numpy(), fitness)
        self.load_mean()
        self.fitness = []
        self.prev_steps, self.gen_steps = self.gen_steps, 0
        self.ask()
        stats = {"generation": self.es.generation, "fitness_mean": fitness.mean(), "fitness_max": fitness.max(),
                 "generation_steps": self.prev_steps, **self.es.diagnostics()}
        self.logs = {k: torch.tensor(float(v)) for k, v in stats.items()}
        self.logs.update(self.gradient_phase())

    def gradient_phase(self) -> dict[str, Tensor]:
        """Each of the first n_grad individuals in turn: prev_steps // n_grad critic steps, then prev_steps
        actor steps (the reference's ratio: one critic and n_grad actor updates per collected step).
        prev_steps >= n_actors >= n_grad: every rollout has at least one step. Returns the mean losses."""
        critic_steps, actor_steps = self.prev_steps // self.n_grad, self.prev_steps
        # Running sums, not per-step lists: a list of every step's loss tensors grows with the generation.
        critic_sum, actor_sums = torch.zeros((), device=self.device), {}
        for slot in range(self.n_grad):
            self.learner.load(slot)
            for _ in range(critic_steps):
                critic_sum = critic_sum + self.learner.critic_step(self.buffer)
            for _ in range(actor_steps):
                for key, value in self.learner.actor_step(self.buffer).items():
                    actor_sums[key] = actor_sums.get(key, 0.0) + value
            self.learner.store()
        logs = {key: total / (self.n_grad * actor_steps) for key, total in actor_sums.items()}
        return {**logs, "critic_loss": critic_sum / (self.n_grad * critic_steps)}

    # ----- the loop's hooks ------------------------------------------------------------------------------
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """explore: the current individual's deterministic action (fitness rollouts carry no noise, as in
        CEM-RL); otherwise the distribution mean's."""
        with torch.no_grad():
            obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            if explore:
                self.episode_acts += 1
                self.gen_steps += 1
                action = self.population(obs_t)[0][len(self.fitness), 0]
            else:
                action = self.mean_actor(obs_t)[0][0, 0]
        return action.cpu().numpy()

    def update(self, buffer: ReplayBuffer) -> dict[str, Tensor]:
        """No per-step training: the gradient phase runs at generation ends, on this buffer. Returns the
        last generation's statistics, so the loop's every-log_every-updates rows carry them."""
        self.buffer = buffer
        return self.logs

    @property
    def diagnostics(self) -> Diagnostics:
        return self

    def actor_outputs(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        return self.population(obs)

    def actor_layers(self, obs: Tensor) -> list[Tensor]:
        return self.population.hidden(obs)

    def actor_values(self, obs: Tensor) -> Tensor:
        """Q1(s, pi_i(s)) of the shared critic, the value every gradient actor's loss maximises (TD3's)."""
        actions, _ = self.population(obs)
        n, b, a = actions.shape
        q = self.learner.critics(obs.expand(n, -1, -1).reshape(n * b, -1), actions.reshape(n * b, a), slice(0, 1))
        return q.reshape(n, b)

    # ----- state ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"population": self.population.state_dict(), "learner": self.learner.state_dict(),
                "es": self.es.state_dict(), "fitness": list(self.fitness), "episode_acts": self.episode_acts,
                "gen_steps": self.gen_steps, "prev_steps": self.prev_steps, "logs": dict(self.logs)}

    def load_state_dict(self, state: dict) -> None:
        self.population.load_state_dict(state["population"])
        self.learner.load_state_dict(state["learner"])
        self.es.load_state_dict(state["es"])
        self.load_mean()
        self.fitness = [float(f) for f in state["fitness"]]
        self.episode_acts, self.gen_steps = int(state["episode_acts"]), int(state["gen_steps"])
        self.prev_steps = int(state["prev_steps"])
        self.logs = dict(state["logs"])


class CMAES(CEMRL):
    name = "cmaes"
    config_class = CMAESConfig
    strategy = "sepcmaes"


class CEPG(CEMRL):
    name = "cepg"
    config_class = CEPGConfig
    strategy = "sepcem"
