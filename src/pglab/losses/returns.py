"""Returns and advantages of on-policy rollouts: GAE(γ, λ) and Monte-Carlo reward-to-go.

Rollouts are time-major, ``[T, B]`` (any trailing shape works: the scan runs over the
leading axis only). Two kinds of episode end are kept apart (Pardo et al. 2018, "Time
limits in RL"):

* ``terminated`` — a true terminal state: its value is zero, nothing is bootstrapped;
* ``truncated`` — a cut (time limit, or any reset that is not a terminal): the return
  continues past the cut with the value of the *true* next observation, i.e. the final
  observation of the episode, before the vector env reset it.

Both stop the backward recursion, so no credit leaks from the next episode into this one.
``next_values[t]`` must therefore be V of the true s_{t+1}, which on an auto-reset vector
env is *not* ``values[t + 1]`` (the first state of the next episode).

Dtypes follow the inputs: float32 rollouts give float32 results whatever JAX's default
float; γ and λ are cast to the rollout dtype.
"""

from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp

__all__ = ["gae", "discounted_returns"]


def _check_unit(name: str, value) -> None:
    # Only Python numbers are checked: a traced γ (a vmapped sweep) cannot be, and is trusted.
    if isinstance(value, numbers.Real) and not isinstance(value, bool) \
            and not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")


def _float_dtype(*xs) -> jnp.dtype:
    dtype = jnp.result_type(*xs)
    # Integer rewards (e.g. 0/1 bandits) would make the whole scan integer.
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def gae(rewards: jax.Array, values: jax.Array, next_values: jax.Array,
        terminated: jax.Array, truncated: jax.Array, gamma: float,
        lam: float) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation with separate terminations and truncations.

        δ_t = r_t + γ(1 − terminated_t) V(s_{t+1}) − V(s_t),
        A_t = δ_t + γλ(1 − done_t) A_{t+1},      done_t = terminated_t ∨ truncated_t,

    with A_T := 0 after the last step: the rollout end is bootstrapped through δ_{T−1}
    (which uses ``next_values[T−1]``), not through A_T. The value targets are
    R_t = A_t + V(s_t) (the λ-return).

    Args:
        rewards: r_t [T, B].
        values: V(s_t) [T, B].
        next_values: V(s_{t+1}) [T, B] of the true next observation of step t (on an
            episode end, the final observation before any reset).
        terminated: [T, B] bool or 0/1; s_{t+1} is terminal.
        truncated: [T, B] bool or 0/1; the episode was cut after step t.
        gamma: discount γ ∈ [0, 1].
        lam: GAE λ ∈ [0, 1]; λ = 0 gives the one-step TD error, λ = 1 the Monte-Carlo
            return minus V (see `discounted_returns`).

    Returns:
        (advantages, returns), both [T, B] in the dtype of the rollout.

    Raises:
        ValueError: if γ or λ is a Python number outside [0, 1].

    References:
        Schulman, Moritz, Levine, Jordan, Abbeel (2016), "High-dimensional continuous
        control using generalized advantage estimation", arXiv 1506.02438, eqs. (11)–(16).
    """
    _check_unit("gamma", gamma)
    _check_unit("lam", lam)
    dtype = _float_dtype(rewards, values, next_values)
    rewards, values, next_values = (jnp.asarray(x, dtype) for x in (rewards, values, next_values))
    terminated = jnp.asarray(terminated).astype(bool)
    done = terminated | jnp.asarray(truncated).astype(bool)
    gamma = jnp.asarray(gamma, dtype)
    gl = gamma * jnp.asarray(lam, dtype)
    not_term = 1.0 - terminated.astype(dtype)
    not_done = 1.0 - done.astype(dtype)
    # δ has no sequential dependence, so it is formed outside the scan in one vector op.
    deltas = rewards + gamma * not_term * next_values - values

    def step(adv_next, xs):
        delta, nd = xs
        adv = delta + gl * nd * adv_next
        return adv, adv

    _, advantages = jax.lax.scan(step, jnp.zeros_like(deltas[0]), (deltas, not_done),
                                 reverse=True)
    return advantages, advantages + values


def discounted_returns(rewards: jax.Array, terminated: jax.Array, truncated: jax.Array,
                       bootstrap_values: jax.Array, gamma: float) -> jax.Array:
    """Monte-Carlo reward-to-go, bootstrapped only where the trajectory is cut.

        G_t = r_t + γ(1 − terminated_t)·[(1 − done_t)·G_{t+1} + done_t·b_t],

    with G_T := b_{T−1} at the rollout end, where b_t = ``bootstrap_values[t]`` = V(s_{t+1}).
    So b_t is used only at a truncation that is not a termination, and at t = T−1; pass
    zeros for pure Monte Carlo (REINFORCE). When b_t = V(s_{t+1}) and V(s_{t+1}) equals
    ``values[t+1]`` inside episodes, G = `gae`(..., λ = 1).returns.

    Args:
        rewards: r_t [T, B].
        terminated: [T, B] bool or 0/1.
        truncated: [T, B] bool or 0/1.
        bootstrap_values: V(s_{t+1}) [T, B] of the true next observation of step t.
        gamma: discount γ ∈ [0, 1].

    Returns:
        G [T, B] in the dtype of the rollout.

    Raises:
        ValueError: if γ is a Python number outside [0, 1].

    References:
        Williams (1992), "Simple statistical gradient-following algorithms", Machine
        Learning 8; Sutton & Barto (2018), §13.3; Pardo et al. (2018), arXiv 1712.00378.
    """
    _check_unit("gamma", gamma)
    dtype = _float_dtype(rewards, bootstrap_values)
    rewards, bootstrap_values = jnp.asarray(rewards, dtype), jnp.asarray(bootstrap_values, dtype)
    terminated = jnp.asarray(terminated).astype(bool)
    done = terminated | jnp.asarray(truncated).astype(bool)
    gamma = jnp.asarray(gamma, dtype)
    not_term = 1.0 - terminated.astype(dtype)

    def step(g_next, xs):
        r, nt, d, b = xs
        g = r + gamma * nt * jnp.where(d, b, g_next)
        return g, g

    # Starting the carry at b_{T−1} makes the rollout end behave like a truncation.
    _, returns = jax.lax.scan(step, bootstrap_values[-1],
                              (rewards, not_term, done, bootstrap_values), reverse=True)
    return returns
