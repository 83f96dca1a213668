"""Wrappers around the MJX reaching environment (the way MuJoCo Playground wraps its envs).

``AutoReset`` starts a new episode inside ``step`` once one ends, so a batch of environments
can be stepped in ``lax.scan`` without leaving the device, and keeps the statistics of each
finished episode in ``State.metrics`` (return and every reward term per arm, success, steps,
collisions), since after the reset the episode itself is gone.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_grasp import reach
from mjx_grasp.env import CARRIED_DATA_FIELDS, ReachEnv
from mjx_grasp.observation import N_AGENTS
from mjx_grasp.reach import State


class AutoReset:
    """``reset(key, mode) -> State`` and ``step(state, action) -> State`` like the env itself;
    a step that ends an episode returns the next episode's first state, with this step's
    outcome (reward, terms, flags, ``final_obs``) and the finished episode's ``metrics``."""

    def __init__(self, env: ReachEnv) -> None:
        self.env = env
        self.cfg = env.cfg

    def empty_metrics(self) -> dict[str, jax.Array]:
        zeros, terms = jnp.zeros(N_AGENTS), self.env.term_names
        return {"episode_return": zeros, "running_return": zeros,
                "episode_terms": {k: zeros for k in terms}, "running_terms": {k: zeros for k in terms},
                "episode_done": jnp.array(False), "episode_success": jnp.array(False),
                "episode_steps": jnp.array(0, jnp.int32), "episode_mode": jnp.array(0, jnp.int32),
                "episode_collisions": jnp.zeros(N_AGENTS, jnp.int32),
                "running_collisions": jnp.zeros(N_AGENTS, jnp.int32)}

    def reset(self, key: jax.Array, mode: jax.Array | int | None = None, disturbed: jax.Array | bool = True,
              belt_cap: jax.Array | float = 1.0) -> State:
        return self.env.reset(key, mode, disturbed=disturbed, belt_cap=belt_cap).replace(metrics=self.empty_metrics())

    def step(self, state: State, action: jax.Array) -> State:
        keys = self.env.step_keys(state.rng)
        stepped = self.env.step_with_keys(state, action, keys)
        ended = stepped.terminated | stepped.truncated
        m = state.metrics
        keep = lambda running, total: jnp.where(ended, running, total)
        ret = m["running_return"] + stepped.reward
        terms = {k: m["running_terms"][k] + stepped.terms[k] for k in stepped.terms}
        cols = m["running_collisions"] + stepped.collided.astype(jnp.int32)
        metrics = {"episode_return": keep(ret, m["episode_return"]), "running_return": jnp.where(ended, 0.0, ret),
                   "episode_terms": {k: keep(v, m["episode_terms"][k]) for k, v in terms.items()},
                   "running_terms": {k: jnp.where(ended, 0.0, v) for k, v in terms.items()},
                   "episode_done": ended, "episode_success": reach.succeeded(stepped, jnp),
                   "episode_steps": stepped.step_count, "episode_mode": state.task.mode,
                   "episode_collisions": keep(cols, m["episode_collisions"]),
                   "running_collisions": jnp.where(ended, 0, cols)}
        stepped = stepped.replace(metrics=metrics)
        fresh = self.env.reset_to_task(self.env.sample_task(keys.reset_task), keys.reset_stream, state.step_size,
                                       disturbed=state.disturbed, belt_cap=state.belt_cap)
        fresh = fresh.replace(final_obs=stepped.obs, reward=stepped.reward,
                              terms=stepped.terms, was_active=stepped.was_active, terminated=stepped.terminated,
                              truncated=stepped.truncated, collided=stepped.collided, metrics=metrics)
        pick = lambda f, s: jnp.where(ended, f, s)
        # Of mjx.Data only the fields that carry state from step to step are reset; the rest
        # (positions, contacts, ...) is derived and recomputed by the next step's physics.
        data = stepped.data.replace(**{k: pick(getattr(fresh.data, k), getattr(stepped.data, k))
                                       for k in CARRIED_DATA_FIELDS})
        out = jax.tree_util.tree_map(pick, fresh.replace(data=None), stepped.replace(data=None))
        return out.replace(data=data)
