"""A plain PyTorch eager MATD3 (the paper's networks and update), the anchor of the benches:
``update_throughput.py`` times its update, ``paper_style.py`` runs the paper's loop with it.

Two agents, each with a tanh actor on its own observation and twin critics on the global
state and both actions; target smoothing, clipped double Q, a delayed actor and soft targets
(``mjx_grasp.agents`` is the jitted version of the same thing). Needs torch (the ``bench``
extra).
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from mjx_grasp.config import AgentConfig
from mjx_grasp.observation import ACT_SIZE, N_AGENTS, OBS_SIZE


def _mlp(sizes: list[int], tanh: bool) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(torch.nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    if tanh:
        layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers)


class TorchMATD3:
    """The update on a batch of tensors: obs [B, 2, 22], act [B, 2, 6], rew [B, 2], next_obs,
    and done [B, 2] (1 where the arm's episode ended in the transition's next state)."""

    def __init__(self, cfg: AgentConfig = AgentConfig(), seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.cfg = cfg
        glob = N_AGENTS * (OBS_SIZE + ACT_SIZE)
        self.actors = [_mlp([OBS_SIZE, *cfg.actor_hidden, ACT_SIZE], True) for _ in range(N_AGENTS)]
        self.critics = [[_mlp([glob, *cfg.critic_hidden, 1], False) for _ in range(2)] for _ in range(N_AGENTS)]
        self.t_actors, self.t_critics = copy.deepcopy(self.actors), copy.deepcopy(self.critics)
        self.a_opt = [torch.optim.Adam(a.parameters(), lr=cfg.actor_lr) for a in self.actors]
        self.c_opt = [torch.optim.Adam([p for c in cs for p in c.parameters()], lr=cfg.critic_lr) for cs in self.critics]
        self.steps = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Both arms' deterministic actions for one observation [2, 22]."""
        x = torch.as_tensor(obs, dtype=torch.float32)
        return torch.stack([self.actors[j](x[j]) for j in range(N_AGENTS)]).numpy()

    def update(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, next_obs: torch.Tensor,
               done: torch.Tensor) -> None:
        cfg, b = self.cfg, obs.shape[0]
        with torch.no_grad():
            na = torch.stack([self.t_actors[j](next_obs[:, j]) for j in range(N_AGENTS)], 1)
            smooth = (cfg.policy_noise * torch.randn_like(na)).clamp(-cfg.noise_clip, cfg.noise_clip)
            na = (na + smooth).clamp(-1, 1)
            x_next = torch.cat([next_obs.reshape(b, -1), na.reshape(b, -1)], -1)
        x = torch.cat([obs.reshape(b, -1), act.reshape(b, -1)], -1)
        for j in range(N_AGENTS):
            with torch.no_grad():
                q_next = torch.min(self.t_critics[j][0](x_next), self.t_critics[j][1](x_next))[:, 0]
                y = rew[:, j] + cfg.gamma * (1 - done[:, j]) * q_next
            loss = sum(((c(x)[:, 0] - y) ** 2).mean() for c in self.critics[j])
            self.c_opt[j].zero_grad()
            loss.backward()
            self.c_opt[j].step()
        if self.steps % cfg.policy_delay == 0:
            for j in range(N_AGENTS):
                a = act.clone()
                a[:, j] = self.actors[j](obs[:, j])
                q = self.critics[j][0](torch.cat([obs.reshape(b, -1), a.reshape(b, -1)], -1))
                loss = -q.mean()
                self.a_opt[j].zero_grad()
                loss.backward()
                self.a_opt[j].step()
            with torch.no_grad():
                pairs = [(self.actors[j], self.t_actors[j]) for j in range(N_AGENTS)]
                pairs += [(self.critics[j][k], self.t_critics[j][k]) for j in range(N_AGENTS) for k in range(2)]
                for net, tgt in pairs:
                    for p, tp in zip(net.parameters(), tgt.parameters()):
                        tp.mul_(1 - cfg.tau).add_(cfg.tau * p)
        self.steps += 1
