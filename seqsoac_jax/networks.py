"""Per-option networks: tanh-Gaussian actor, twin critics Q(s, ω, a), Bernoulli termination β_ω(s).

Each function here acts on ONE option's parameters; the learner stacks the options' parameters
along a leading axis and `jax.vmap`s over it. Inputs arrive already masked by the option's state
abstraction (a zeroed input has zero gradient into its first-layer weights' effect on the output).

The actor outputs a Gaussian over the full action vector but only the option's learned dims count:
the log-likelihood sums over them alone, and the others are replaced by the default action
(Section 3.4, Algorithm 4 line 2). An option with no learned dims has log π = 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(self.out)(x)


class Networks:
    """The three roles' modules and their single-option apply functions."""

    def __init__(self, obs_size: int, action_size: int, actor_hidden, critic_hidden, term_hidden):
        self.obs_size, self.action_size = obs_size, action_size
        self.actor = MLP(tuple(actor_hidden), 2 * action_size)
        self.critic = MLP(tuple(critic_hidden), 1)
        self.term = MLP(tuple(term_hidden), 1)

    def init(self, key: jax.Array, num_options: int) -> dict:
        """Every option's parameters, stacked: actor [N, ...], critic [N, 2, ...], term [N, ...]."""
        ka, kc, kt = jax.random.split(key, 3)
        obs = jnp.zeros((self.obs_size,))
        sa = jnp.zeros((self.obs_size + self.action_size,))

        def stack(module, k, x, shape):
            keys = jax.random.split(k, shape[0] * (shape[1] if len(shape) > 1 else 1))
            keys = keys.reshape(*shape, *keys.shape[1:])
            f = lambda kk: module.init(kk, x)  # noqa: E731
            for _ in shape:
                f = jax.vmap(f)
            return f(keys)

        return {
            "actor": stack(self.actor, ka, obs, (num_options,)),
            "critic": stack(self.critic, kc, sa, (num_options, 2)),
            "termination": stack(self.term, kt, obs, (num_options,)),
        }

    # --- one option -----------------------------------------------------------------------------

    def actor_dist(self, params, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = self.actor.apply(params, obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)

    def sample_action(
        self, params, obs: jax.Array, learned: jax.Array, key: jax.Array, deterministic=False
    ) -> tuple[jax.Array, jax.Array]:
        """(tanh-squashed action [A], log π over the learned dims only)."""
        mean, log_std = self.actor_dist(params, obs)
        std = jnp.exp(log_std)
        eps = jax.random.normal(key, mean.shape)
        u = mean if deterministic else mean + std * eps
        # log N(u; mean, std) - log|d tanh(u)/du|, the latter as 2(log 2 - u - softplus(-2u)).
        logp = -0.5 * jnp.square((u - mean) / std) - log_std - 0.5 * jnp.log(2 * jnp.pi)
        logp = logp - 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
        return jnp.tanh(u), jnp.sum(jnp.where(learned, logp, 0.0), axis=-1)

    def q_values(self, critic_params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Both critics' Q(s, ω, a), shape [2, ...]."""
        x = jnp.concatenate([obs, action], axis=-1)
        return jax.vmap(lambda p: self.critic.apply(p, x)[..., 0])(critic_params)

    def termination_prob(self, params, obs: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(self.term.apply(params, obs)[..., 0])


def bernoulli_entropy(beta: jax.Array) -> jax.Array:
    """H(β) of Eq. (3.9), safe at β ∈ {0, 1}."""
    b = jnp.clip(beta, 1e-6, 1 - 1e-6)
    return -(b * jnp.log(b) + (1 - b) * jnp.log1p(-b))
