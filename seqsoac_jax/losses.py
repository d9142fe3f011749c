"""SeqSOAC's per-option objectives (Algorithm 5 lines 10-13), for one option's batch.

All functions act on one option ω; the learner vmaps them over the option axis.

- `option_value`: Q(s, k) ≈ min_i Q_targ,i(s, k, ã) - α_k log π_k(ã|s), ã ~ π_k (Eq. 3.13 with
  the target critics; for an option without actor ã is its default action and log π = 0).
- `arrival_value` Û (line 10, Eq. 3.12 with κ_ω H(β), Eq. 3.9): (1 - β_ω(s')) Q(s', ω) +
  β_ω(s') Q(s', ω') + κ_ω H(β_ω(s')); ω' is the chain's successor, or, under option-critic,
  Q(s', ω') is replaced by V_Ω(s') = Σ_k π_Ω(k|s') Q(s', k) (and κ = 0).
- critic loss (line 11): Σ_i mean (Q_i(s, ω, a) - y)², y = r + γ (1 - d) Û, Û held fixed.
- actor loss (line 12): mean α_ω log π_ω(ã|s) - min_i Q_i(s, ω, ã), critics held fixed.
- termination loss (line 13): -mean Û_ϑ(ω, s'), the option values held fixed: gradient ascent
  on Û, i.e. β rises where Q(s', ω') beats Q(s', ω), and is pulled to 0.5 by the κ H(β) term.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from seqsoac_jax.networks import bernoulli_entropy


def arrival_value(beta, value_own, value_next, kappa):
    """Û(ω, s') of Algorithm 5 line 10."""
    return (1.0 - beta) * value_own + beta * value_next + kappa * bernoulli_entropy(beta)


def critic_target(reward, done, gamma, u_hat):
    """y = r + γ (1 - d) Û; truncated steps have d = 0 and bootstrap."""
    return reward + gamma * (1.0 - done) * jax.lax.stop_gradient(u_hat)


def critic_loss(q, y):
    """q: [2, B] both critics, y: [B]."""
    return jnp.sum(jnp.mean(jnp.square(q - y[None]), axis=-1))


def actor_loss(alpha, logp, q_min):
    return jnp.mean(alpha * logp - q_min)


def termination_loss(beta, value_own, value_next, kappa):
    value_own, value_next = jax.lax.stop_gradient(value_own), jax.lax.stop_gradient(value_next)
    return -jnp.mean(arrival_value(beta, value_own, value_next, kappa))
