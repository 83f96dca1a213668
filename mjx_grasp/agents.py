"""Functional MATD3 and MADDPG for two agents (SPEC 4): losses, targets and one jitted update.

Layout of the parameters (pytrees with leading axes):
  actor  (agent,)            one actor per agent
  critic (agent, twin)       MATD3: two centralised critics per agent; MADDPG: one (twin = 1)
Adam on stacked parameters is elementwise, so it is exactly one optimizer per agent and net.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mjx_grasp.config import AgentConfig
from mjx_grasp.networks import Actor, Critic
from mjx_grasp.observation import ACT_SIZE, N_AGENTS, OBS_SIZE


@struct.dataclass
class Transition:
    obs: jax.Array  # (..., 2, 22)
    action: jax.Array  # (..., 2, 6)
    reward: jax.Array  # (..., 2)
    next_obs: jax.Array  # (..., 2, 22)  the observation reached (before any auto-reset)
    terminal: jax.Array  # (..., 2) the agent became done: no bootstrap for it
    truncated: jax.Array  # (...) the step limit ended the episode (bootstrapping continues)
    active: jax.Array  # (..., 2) the agent had a live target: only then does it learn


@struct.dataclass
class AgentState:
    actor: Any
    critic: Any
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any
    updates: jax.Array  # () int32 critic updates done


class MultiAgentTD3:
    """Holds static config and network definitions; every method is pure.

    ``axis_name``: inside ``shard_map`` over a data-parallel mesh axis, each device holds a slice
    of the minibatch; the losses' normalisers and the gradients are summed across the axis, so
    every device applies the gradient of the whole minibatch and the parameters stay identical.
    With one device (None) nothing changes."""

    def __init__(self, cfg: AgentConfig, axis_name: str | None = None, obs_size: int = OBS_SIZE) -> None:
        """``obs_size``: floats per agent observation (``observation.obs_size``; the paper's 22)."""
        cfg.validate()
        self.cfg = cfg
        self.axis_name = axis_name
        self.obs_size = obs_size
        self.twins = 2 if cfg.algo == "matd3" else 1
        self.delay = cfg.policy_delay if cfg.algo == "matd3" else 1
        self.smoothing = cfg.algo == "matd3"
        self.actor_net = Actor(cfg.actor_hidden, ACT_SIZE)
        self.critic_net = Critic(cfg.critic_hidden)
        self.actor_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)

    # ------------------------------------------------------------------ parameters ----
    def init(self, key: jax.Array) -> AgentState:
        ka, kc = jax.random.split(key)
        actor = jax.vmap(lambda k: self.actor_net.init(k, jnp.zeros(self.obs_size)))(jax.random.split(ka, N_AGENTS))
        ck = jax.random.split(kc, N_AGENTS * self.twins).reshape(N_AGENTS, self.twins, -1)
        state0, actions0 = jnp.zeros(N_AGENTS * self.obs_size), jnp.zeros(N_AGENTS * ACT_SIZE)
        critic = jax.vmap(jax.vmap(lambda k: self.critic_net.init(k, state0, actions0)))(ck)
        copy = lambda tree: jax.tree_util.tree_map(jnp.copy, tree)
        return AgentState(actor=actor, critic=critic, target_actor=copy(actor), target_critic=copy(critic),
                          actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
                          updates=jnp.zeros((), jnp.int32))

    # -------------------------------------------------------------------- forward ----
    def act(self, actor_params: Any, obs: jax.Array) -> jax.Array:
        """Deterministic actions (..., 2, 6) from per-agent observations (..., 2, 22)."""
        lead = obs.shape[:-2]
        o = jnp.moveaxis(obs.reshape(-1, N_AGENTS, self.obs_size), 1, 0)  # (2, B, obs)
        a = jax.vmap(self.actor_net.apply)(actor_params, o)
        return jnp.moveaxis(a, 0, 1).reshape(*lead, N_AGENTS, ACT_SIZE)

    def q_values(self, critic_params: Any, obs: jax.Array, actions: jax.Array) -> jax.Array:
        """Q of every (agent, twin) critic: (2, twins, B) for obs (B, 2, 22), actions (B, 2, 6)."""
        s = obs.reshape(obs.shape[0], -1)
        a = actions.reshape(actions.shape[0], -1)
        return jax.vmap(jax.vmap(lambda p: self.critic_net.apply(p, s, a)))(critic_params)

    # -------------------------------------------------------------------- targets ----
    def td_target(self, state: AgentState, batch: Transition, key: jax.Array) -> jax.Array:
        """y_j = r_j + gamma (1 - terminal_j) min_k Q'_jk(s', a~') for each agent: (2, B)."""
        a_next = self.act(state.target_actor, batch.next_obs)
        if self.smoothing:
            noise = jnp.clip(self.cfg.policy_noise * jax.random.normal(key, a_next.shape),
                             -self.cfg.noise_clip, self.cfg.noise_clip)
            a_next = jnp.clip(a_next + noise, -1.0, 1.0)
        q_next = jnp.min(self.q_values(state.target_critic, batch.next_obs, a_next), axis=1)  # (2, B)
        not_terminal = 1.0 - batch.terminal.T.astype(jnp.float32)
        return batch.reward.T + self.cfg.gamma * not_terminal * q_next

    # ------------------------------------------------------------ data parallelism ----
    def _across(self, x: Any) -> Any:
        """Sum over the data-parallel devices (identity on one device)."""
        return x if self.axis_name is None else jax.lax.psum(x, self.axis_name)

    # --------------------------------------------------------------------- update ----
    def update(self, state: AgentState, batch: Transition, weights: jax.Array, key: jax.Array
               ) -> tuple[AgentState, jax.Array, dict[str, jax.Array]]:
        """One critic update (every call) and, every ``delay`` calls, one actor update and a soft
        update of the targets. Returns the new state, per-sample priorities' TD errors (B,) and
        losses."""
        cfg = self.cfg
        y = jax.lax.stop_gradient(self.td_target(state, batch, key))  # (2, B)
        active = batch.active.T.astype(jnp.float32)  # (2, B)
        denom = jnp.maximum(self._across(active.sum(-1)), 1.0)  # per agent, over the whole minibatch

        def critic_loss(params):
            q = self.q_values(params, batch.obs, batch.action)  # (2, twins, B)
            delta = q - y[:, None, :]
            per_agent = jnp.sum(weights * active[:, None, :] * delta ** 2, axis=-1) / denom[:, None]
            return jnp.sum(per_agent), delta

        (c_loss, delta), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic)
        c_loss, c_grads = self._across(c_loss), self._across(c_grads)
        c_upd, critic_opt = self.critic_tx.update(c_grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, c_upd)
        # SPEC 4: sigma_i = mean over the twin critics of |delta|, then combined over active agents
        sigma = jnp.mean(jnp.abs(delta), axis=1)  # (2, B)
        if cfg.priority_combine == "mean":
            td = jnp.sum(sigma * active, 0) / jnp.maximum(active.sum(0), 1.0)
        else:
            td = jnp.max(jnp.where(active > 0, sigma, 0.0), axis=0)
        updates = state.updates + 1
        state = state.replace(critic=critic, critic_opt=critic_opt, updates=updates)
        state, a_loss = jax.lax.cond(updates % self.delay == 0, self._actor_step, lambda s, b: (s, jnp.nan),
                                     state, batch)
        return state, jax.lax.stop_gradient(td), {"critic_loss": c_loss, "actor_loss": a_loss}

    def _actor_step(self, state: AgentState, batch: Transition) -> tuple[AgentState, jax.Array]:
        active = batch.active.T.astype(jnp.float32)
        denom = jnp.maximum(self._across(active.sum(-1)), 1.0)

        def actor_loss(params):
            a_new = self.act(params, batch.obs)  # (B, 2, 6)
            losses = []
            for j in range(N_AGENTS):  # agent j's action from its actor, the other's from the buffer
                a = batch.action.at[:, j].set(a_new[:, j])
                qj = self.q_values(jax.tree_util.tree_map(lambda p, j=j: p[j:j + 1, :1], state.critic), batch.obs, a)[0, 0]
                losses.append(-jnp.sum(active[j] * qj) / denom[j])
            return jnp.sum(jnp.stack(losses))

        a_loss, a_grads = jax.value_and_grad(actor_loss)(state.actor)
        a_loss, a_grads = self._across(a_loss), self._across(a_grads)
        a_upd, actor_opt = self.actor_tx.update(a_grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, a_upd)
        tau = self.cfg.tau
        soft = lambda t, s: (1.0 - tau) * t + tau * s
        return state.replace(actor=actor, actor_opt=actor_opt,
                             target_actor=jax.tree_util.tree_map(soft, state.target_actor, actor),
                             target_critic=jax.tree_util.tree_map(soft, state.target_critic, state.critic)), a_loss
