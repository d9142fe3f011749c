"""seqsoac-jax: the Sequential Soft Option Actor-Critic with subtask-focused rewards, in JAX."""

__version__ = "0.1.0"
