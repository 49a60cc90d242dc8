"""What every deep agent provides, and the small pieces they share.

An agent is a bundle of pure functions over its state pytree; it knows nothing of envs,
loops or files. All actions live in the normalised box [-1, 1]^d (see `pglab.networks`).
The loop `pglab.training.offpolicy` vmaps these functions over seeds and jits them.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from pglab.optim import preconditioned_sgld

Batch = dict[str, jax.Array]  # obs [B, o], action [B, a], reward [B], next_obs [B, o], terminated [B]
Metrics = dict[str, jax.Array]


class Agent(NamedTuple):
    """The functions the training loop calls.

    Attributes:
        config: the agent's frozen config.
        init: (key, hyper=None) -> state; ``hyper`` holds the traced hyperparameters
            (default: the config's).
        act: (state, obs [o]) -> action [a]; deterministic, used in evaluation.
        explore: (state, obs [o]) -> (state, action [a]); the collection action before any
            host-side action noise (SAC samples, TD3 uses its actor or its perturbed copy).
        update: (state, batch, update_actor: static bool) -> (state, metrics).
        on_episode_start: (state, done: bool[]) -> state; re-perturbs parameter noise.
        adapt_exploration: (state, obs [B, o]) -> (state, metrics); parameter-noise scale.
        action_noise: (seed, lane config=None) -> host noise object with
            sample()/reset()/state_dict(), or None.
        policy_delay: update_actor is True on every `policy_delay`-th update.
        uses_param_noise: whether `on_episode_start` / `adapt_exploration` do anything.
        adapt_every: env steps between parameter-noise adaptations.
        networks: name -> `FlatModule` (the state holds flat parameter vectors).
        exploration_metrics: state -> metrics of the exploration state (parameter noise).
        hyper: config -> the pytree of traced hyperparameters ``init`` accepts (the
            fields `pglab.agents.Algorithm.traced` names).
        critic_step_keeps_policy: an update with ``update_actor=False`` leaves every field
            `explore` reads unchanged, and `explore` returns its state unchanged (TD3's
            delayed policy updates): the collection action is the same before such an
            update as after it.
    """

    config: Any
    init: Callable
    act: Callable
    explore: Callable
    update: Callable
    on_episode_start: Callable
    adapt_exploration: Callable
    action_noise: Callable[[int], Any]
    policy_delay: int = 1
    uses_param_noise: bool = False
    adapt_every: int = 50
    networks: dict = {}
    exploration_metrics: Callable = lambda state: {}
    hyper: Callable = lambda cfg: ()
    critic_step_keeps_policy: bool = False


def polyak(target: Any, online: Any, tau: float) -> Any:
    """θ' ← τθ + (1 − τ)θ' (Lillicrap et al. 2015), leaf by leaf."""
    return optax.incremental_update(online, target, tau)


def with_key(opt_state: Any, key: jax.Array) -> Any:
    """Give an optimiser state that carries a PRNG key (SGLD) a fresh per-seed key.

    `preconditioned_sgld` fixes its key when built; each seed of a vmapped batch needs its
    own, drawn from the seed's key, so the Langevin noise differs across seeds.
    """
    if hasattr(opt_state, "key") and hasattr(opt_state, "_replace"):
        return opt_state._replace(key=key)
    return opt_state


def actor_optimizer(kind: str, lr: float, *, rms_decay: float, rms_eps: float, beta: float,
                    anneal_r: float) -> optax.GradientTransformation:
    """The actor's optimiser by name: ``adam``, ``rmsprop`` or ``langevin``.

    ``langevin`` is `preconditioned_sgld` (TD3-ALD eqs. 5–7, 12); ``rmsprop`` uses the same
    accumulator (decay γ_rms, δ inside the square root, no bias correction) without noise or
    temperature, so configurations (a)/(b) and (c)–(e) differ only in the Langevin terms.
    """
    if kind == "adam":
        return optax.adam(lr)
    if kind == "rmsprop":
        return optax.rmsprop(lr, decay=rms_decay, eps=rms_eps, eps_in_sqrt=True)
    if kind == "langevin":
        return preconditioned_sgld(lr, beta, anneal_r=anneal_r, rms_decay=rms_decay,
                                   eps=rms_eps)
    raise ValueError(f"actor_optimizer must be 'adam', 'rmsprop' or 'langevin', got {kind!r}")


def no_op_episode_start(state: Any, done: jax.Array) -> Any:
    del done
    return state


def no_op_adapt(state: Any, obs: jax.Array) -> tuple[Any, Metrics]:
    del obs
    return state, {}


def no_metrics(state: Any) -> Metrics:
    del state
    return {}


def f32(x: Any) -> jax.Array:
    return jnp.asarray(x, jnp.float32)
