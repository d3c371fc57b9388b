"""Soft actor-critic with an optional image autoencoder (SAC-AE / RAE style), as pure functions.

Observations are dicts {"state": (S,), optional "image": (C, H, W) in [0, 1]}. With an
image, a conv encoder maps it to a latent z and actor and critic see concat(state, z);
without one they see the state alone (sensor-free ablation, Pendulum).

Who trains what, per gradient step (`update`):
  * critic loss  -> twin Q networks and the encoder (critic learning rate);
  * actor loss   -> actor, on *detached* encoder features;
  * alpha loss   -> log_alpha, towards the target entropy (default -action_dim);
  * reconstruction loss (+ lambda_z ||z||^2, + decoder weight decay, + state_prediction x the
    state-prediction loss, + error_prediction x the label-prediction loss) -> encoder, decoder and
    the linear state and label heads (autoencoder learning rate);
  * target critic and its own encoder copy follow by Polyak averaging with rate tau.

Sizes are static (`SacConfig`); the numbers one sweeps over (learning rates, gamma, tau,
lambda_z, decoder weight decay, initial alpha) are arrays in `SacHparams`, which rides in
`SacState`, so `vmap(init)` over keys and hparams gives independent agents.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import linen as nn
from flax import struct

from sacgmm_jax.rl import replay
from sacgmm_jax.rl.losses import actor_loss, alpha_loss, critic_loss, polyak, td_target
from sacgmm_jax.rl.autoencoder import Decoder, Encoder, check_image_shape, check_layers, latent_reconstruction_loss
from sacgmm_jax.rl.networks import GaussianActor, TwinCritic, activation, sample_tanh_gaussian

HPARAM_NAMES = (
    "actor_lr", "critic_lr", "alpha_lr", "ae_lr", "gamma", "tau",
    "lambda_z", "decoder_weight_decay", "init_alpha", "state_prediction",
)


@dataclasses.dataclass(frozen=True)
class SacConfig:
    """Static SAC settings, and the defaults for `SacHparams`.

    The defaults are the SAC every agent of this repo trains with. Where they depart from the
    paper's code (init_alpha 1.0, latent_dim 50, ae_lr 3e-5, plain critic, raw state), the
    reason is at the field and the measurements in BENCHMARKS.md, "SAC departures from the
    paper". lambda_z 1e-6 and decoder_weight_decay 1e-7 are RAE's (the original SAC-GMM code
    shipped lambda_z = 0). target_entropy None means -action_dim of the SAC action.
    """

    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    # LayerNorm in the critic's hidden layers: plain critics overshot the largest possible return
    critic_layer_norm: bool = True
    # standardise the state vector by running statistics (`observe`): poses in metres vary by ~1 cm
    # where it matters, and unscaled the policy ignored them
    normalize_state: bool = True
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    batch_size: int = 256
    latent_dim: int = 16
    encoder_features: tuple[int, ...] = (16, 32, 64)
    encoder_patches: tuple[int, ...] = (2, 2, 2)   # () = 4x4 stride-2 convolutions (autoencoder.py)
    spatial_softmax: bool = False  # the latent from the last maps' keypoints (autoencoder.Encoder)
    target_entropy: float | None = None
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    ae_lr: float = 1e-3             # RAE's rate: at the paper's 3e-5 the reconstruction barely moved
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 0.1         # from 1.0 the entropy bonus of a 39-D action outweighed the reward
    lambda_z: float = 1e-6
    decoder_weight_decay: float = 1e-7
    # Beyond the paper (0 = its autoencoder): weight of an auxiliary loss that predicts the SAC
    # state vector (standardised as the actor sees it) from the image latent by a linear head.
    # The state holds the *observed* target, i.e. the true one plus zero-mean noise the image
    # cannot know, so the best prediction from the image is the true target: the latent is
    # pushed to locate the object, which the reconstruction alone barely does (BENCHMARKS.md,
    # "What the lever's latent holds"). Uses only what the agent observes.
    state_prediction: float = 0.0
    # Beyond the paper (0 = its autoencoder), and simulation-only: weight of a loss that predicts
    # each transition's label (`replay.Transition.label`, e.g. the target's observation error that
    # a simulator knows) from the image latent by its own linear head. The label trains the
    # encoder alone: actor and critic never read it, so the policy still acts on what it
    # observes. Static (it decides whether the buffer holds labels); `init` needs `label_dim`.
    error_prediction: float = 0.0

    def __post_init__(self):
        activation(self.activation)
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be non-empty positive widths, got {self.hidden}")
        check_layers(self.encoder_features, self.encoder_patches)
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {self.latent_dim}")
        if not self.log_std_min < self.log_std_max:
            raise ValueError(f"need log_std_min < log_std_max, got {self.log_std_min}, {self.log_std_max}")
        _check_hparam_values({k: getattr(self, k) for k in HPARAM_NAMES})
        if not (math.isfinite(self.error_prediction) and self.error_prediction >= 0):
            raise ValueError(f"error_prediction must be a finite weight >= 0, got {self.error_prediction}")


def _check_hparam_values(values: dict[str, Any]) -> None:
    """Range checks on concrete values (skipped for traced ones, e.g. inside vmap)."""
    for name, v in values.items():
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
            continue
        positive = name == "init_alpha" or name.endswith("_lr")
        unit = name in ("gamma", "tau")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {v}")
        if positive and not np.all(arr > 0):
            raise ValueError(f"{name} must be > 0, got {v}")
        if unit and not np.all((arr >= 0) & (arr <= 1)):
            raise ValueError(f"{name} must lie in [0, 1], got {v}")
        if not positive and not unit and not np.all(arr >= 0):
            raise ValueError(f"{name} must be >= 0, got {v}")


@struct.dataclass
class SacHparams:
    """Array-valued hyperparameters, () each for one agent (leading axes under vmap)."""

    actor_lr: jax.Array
    critic_lr: jax.Array
    alpha_lr: jax.Array
    ae_lr: jax.Array
    gamma: jax.Array
    tau: jax.Array
    lambda_z: jax.Array
    decoder_weight_decay: jax.Array
    init_alpha: jax.Array
    state_prediction: jax.Array

    @classmethod
    def from_config(cls, config: SacConfig, **overrides) -> "SacHparams":
        """The config's defaults as float32 arrays, with `overrides` (scalars or arrays)."""
        unknown = sorted(set(overrides) - set(HPARAM_NAMES))
        if unknown:
            raise ValueError(f"unknown hparam(s) {unknown}; valid: {list(HPARAM_NAMES)}")
        values = {k: overrides.get(k, getattr(config, k)) for k in HPARAM_NAMES}
        _check_hparam_values(values)
        return cls(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


@struct.dataclass
class SacState:
    """Everything one agent needs.

    params:        {"actor", "critic"[, "encoder", "decoder", "state_head"[, "error_head"]]}
    target_params: {"critic"[, "encoder"]}
    opt_state:     Adam moments: {"actor", "critic" (critic + encoder), "alpha"[, "ae" (encoder, decoder,
                   state head[, error head])]}
    log_alpha:     () temperature, log scale.
    step:          () int32 gradient steps taken.
    state_stats:   running (count (), mean (S,), sum of squared deviations (S,)) of the state
                   vectors seen by `observe`; with config.normalize_state, actor and critic see
                   (state - mean) / std. Unused otherwise.
    """

    params: dict
    target_params: dict
    opt_state: dict
    log_alpha: jax.Array
    hparams: SacHparams
    step: jax.Array
    state_stats: tuple[jax.Array, jax.Array, jax.Array]
    config: SacConfig = struct.field(pytree_node=False)
    action_dim: int = struct.field(pytree_node=False)
    state_dim: int = struct.field(pytree_node=False)
    image_shape: tuple[int, int, int] | None = struct.field(pytree_node=False)
    label_dim: int = struct.field(pytree_node=False, default=0)   # L of the labels the error head predicts

    @property
    def target_entropy(self) -> float:
        te = self.config.target_entropy
        return -float(self.action_dim) if te is None else float(te)


class Networks(NamedTuple):
    actor: GaussianActor
    critic: TwinCritic
    encoder: Encoder | None
    decoder: Decoder | None
    state_head: nn.Dense | None   # latent -> standardised state (`SacConfig.state_prediction`)
    error_head: nn.Dense | None = None   # latent -> label (`SacConfig.error_prediction`)


def make_networks(config: SacConfig, action_dim: int, image_shape: tuple[int, int, int] | None,
                  state_dim: int, label_dim: int = 0) -> Networks:
    """The flax modules for these sizes (no parameters); an error head with label_dim > 0."""
    actor = GaussianActor(action_dim, config.hidden, config.activation, config.log_std_min, config.log_std_max)
    critic = TwinCritic(config.hidden, config.activation, layer_norm=config.critic_layer_norm)
    if image_shape is None:
        return Networks(actor, critic, None, None, None)
    encoder = Encoder(config.latent_dim, config.encoder_features, config.encoder_patches,
                      spatial_softmax=config.spatial_softmax)
    decoder = Decoder(image_shape, config.encoder_features, config.encoder_patches)
    return Networks(actor, critic, encoder, decoder, nn.Dense(state_dim),
                    nn.Dense(label_dim) if label_dim else None)


def _nets(state: SacState) -> Networks:
    return make_networks(state.config, state.action_dim, state.image_shape, state.state_dim, state.label_dim)


def check_obs_spec(obs_spec: dict[str, Any], n_conv: int, patches: tuple[int, ...] = ()
                   ) -> tuple[int, tuple[int, int, int] | None]:
    """(state_dim, image_shape or None) from {"state": (S,), optional "image": (C, H, W)}."""
    unknown = sorted(set(obs_spec) - {"state", "image"})
    if "state" not in obs_spec or unknown:
        raise ValueError(f"obs_spec must have 'state' and optionally 'image', got keys {sorted(obs_spec)}")
    state_shape = tuple(obs_spec["state"].shape)
    if len(state_shape) != 1:
        raise ValueError(f"obs 'state' must be a vector (S,), got shape {state_shape}")
    image_shape = None
    if "image" in obs_spec:
        image_shape = check_image_shape(obs_spec["image"].shape, n_conv, patches)
    return state_shape[0], image_shape


def _check_obs(state: SacState, obs: dict[str, jax.Array], what: str) -> None:
    keys = {"state", "image"} if state.image_shape else {"state"}
    if set(obs) != keys:
        raise ValueError(f"{what} must have keys {sorted(keys)}, got {sorted(obs)}")
    if obs["state"].shape[-1:] != (state.state_dim,):
        raise ValueError(f"{what}['state'] must end in ({state.state_dim},), got {obs['state'].shape}")
    if state.image_shape and obs["image"].shape[-3:] != state.image_shape:
        raise ValueError(f"{what}['image'] must end in {state.image_shape}, got {obs['image'].shape}")


def init(
    key: jax.Array,
    config: SacConfig,
    obs_spec: dict[str, Any],
    action_dim: int,
    hparams: SacHparams | None = None,
    label_dim: int = 0,
) -> SacState:
    """Fresh agent. obs_spec: {"state": shape-(S,) spec[, "image": (C, H, W)]}; actions in [-1, 1]^action_dim.
    label_dim: L of the batches' labels (`replay.Transition.label`) that `config.error_prediction`
    > 0 trains the image latent to predict: > 0 exactly when that weight is, with an image (without
    one there is no latent to teach, and the weight is ignored)."""
    if int(action_dim) < 1:
        raise ValueError(f"action_dim must be >= 1, got {action_dim}")
    action_dim, label_dim = int(action_dim), int(label_dim)
    state_dim, image_shape = check_obs_spec(obs_spec, len(config.encoder_features), config.encoder_patches)
    if label_dim and image_shape is None:
        raise ValueError(f"labels (label_dim {label_dim}) train the image latent; this agent has no image")
    if label_dim < 0 or (image_shape and (label_dim > 0) != (config.error_prediction > 0)):
        raise ValueError(f"an image agent needs label_dim > 0 exactly when error_prediction > 0, got "
                         f"label_dim {label_dim} with error_prediction {config.error_prediction}")
    hparams = SacHparams.from_config(config) if hparams is None else hparams
    nets = make_networks(config, action_dim, image_shape, state_dim, label_dim)
    k_actor, k_critic, k_enc, k_dec = jax.random.split(key, 4)
    feat_dim = state_dim + (config.latent_dim if image_shape else 0)
    params = {
        "actor": nets.actor.init(k_actor, jnp.zeros((feat_dim,))),
        "critic": nets.critic.init(k_critic, jnp.zeros((feat_dim,)), jnp.zeros((action_dim,))),
    }
    if image_shape:
        params["encoder"] = nets.encoder.init(k_enc, jnp.zeros(image_shape))
        params["decoder"] = nets.decoder.init(k_dec, jnp.zeros((config.latent_dim,)))
        # its own key from k_dec, so the other networks start as they did before the head existed
        params["state_head"] = nets.state_head.init(jax.random.fold_in(k_dec, 1), jnp.zeros((config.latent_dim,)))
    if label_dim:
        params["error_head"] = nets.error_head.init(jax.random.fold_in(k_dec, 2), jnp.zeros((config.latent_dim,)))
    target_keys = ("critic", "encoder") if image_shape else ("critic",)
    log_alpha = jnp.log(hparams.init_alpha)
    adam = optax.scale_by_adam()
    opt_state = {
        "actor": adam.init(params["actor"]),
        "critic": adam.init({k: params[k] for k in target_keys}),
        "alpha": adam.init(log_alpha),
    }
    if image_shape:
        opt_state["ae"] = adam.init(_ae_params(params))
    return SacState(
        params=params,
        target_params={k: params[k] for k in target_keys},
        opt_state=opt_state,
        log_alpha=log_alpha,
        hparams=hparams,
        step=jnp.zeros((), jnp.int32),
        state_stats=(jnp.zeros(()), jnp.zeros((state_dim,)), jnp.zeros((state_dim,))),
        config=config,
        action_dim=action_dim,
        state_dim=state_dim,
        image_shape=image_shape,
        label_dim=label_dim,
    )


AE_KEYS = ("encoder", "decoder", "state_head", "error_head")   # what the autoencoder loss trains


def _ae_params(params: dict) -> dict:
    """The autoencoder's part of `params` (the heads it has)."""
    return {k: params[k] for k in AE_KEYS if k in params}


_MIN_STATE_STD = 1e-4  # std floor: a constant state entry maps to ~0 instead of dividing by 0


def observe(state: SacState, states: jax.Array) -> SacState:
    """Merge a batch of state vectors (..., S) into the running statistics (Chan et al.'s
    parallel update). Pure; the trainer calls it on every iteration's observations."""
    x = states.reshape(-1, state.state_dim).astype(jnp.float32)
    count, mean, m2 = state.state_stats
    n = jnp.asarray(x.shape[0], jnp.float32)
    batch_mean = jnp.mean(x, axis=0)
    total = count + n
    delta = batch_mean - mean
    mean = mean + delta * n / total
    m2 = m2 + jnp.sum((x - batch_mean) ** 2, axis=0) + delta**2 * count * n / total
    return state.replace(state_stats=(total, mean, m2))


def state_scale(state: SacState) -> tuple[jax.Array, jax.Array] | None:
    """(mean, std) that standardise the state vector, or None without `normalize_state`."""
    if not state.config.normalize_state:
        return None
    count, mean, m2 = state.state_stats
    std = jnp.sqrt(m2 / jnp.maximum(count, 1.0))
    std = jnp.where(count > 1, jnp.maximum(std, _MIN_STATE_STD), 1.0)
    return mean, std


def features(nets: Networks, encoder_params, obs: dict[str, jax.Array], scale=None) -> jax.Array:
    """Actor/critic input (..., S [+ latent]): the state vector (standardised by `scale` =
    (mean, std) if given), with the image latent appended."""
    x = obs["state"]
    if scale is not None:
        x = (x - scale[0]) / scale[1]
    if nets.encoder is None:
        return x
    return jnp.concatenate([x, nets.encoder.apply(encoder_params, obs["image"])], axis=-1)


def act(state: SacState, obs: dict[str, jax.Array], key: jax.Array, deterministic: bool = False) -> jax.Array:
    """Action (..., A) in [-1, 1] for obs with any leading shape; tanh(mean) when deterministic."""
    _check_obs(state, obs, "obs")
    nets = _nets(state)
    s = features(nets, state.params.get("encoder"), obs, state_scale(state))
    mean, log_std = nets.actor.apply(state.params["actor"], s)
    if deterministic:
        return jnp.tanh(mean)
    return sample_tanh_gaussian(key, mean, log_std)[0]


def _adam_step(params, grads, opt_state, lr):
    updates, opt_state = optax.scale_by_adam().update(grads, opt_state)
    return jax.tree.map(lambda p, u: p - lr * u, params, updates), opt_state


def update(state: SacState, batch: replay.Transition, key: jax.Array) -> tuple[SacState, dict[str, jax.Array]]:
    """One gradient step of every loss on a batch (leading axis B on every leaf)."""
    _check_obs(state, batch.obs, "batch.obs")
    _check_obs(state, batch.next_obs, "batch.next_obs")
    if state.label_dim and (batch.label is None or batch.label.shape[-1:] != (state.label_dim,)):
        got = None if batch.label is None else batch.label.shape
        raise ValueError(f"batch.label must end in ({state.label_dim},) for error_prediction, got {got}")
    nets = _nets(state)
    hp = state.hparams
    params, opt_state = dict(state.params), dict(state.opt_state)
    alpha = jnp.exp(state.log_alpha)
    k_next, k_pi = jax.random.split(key)
    scale = state_scale(state)

    # Soft target from the target critic (own encoder copy) and the current actor.
    s_next = jax.lax.stop_gradient(features(nets, params.get("encoder"), batch.next_obs, scale))
    a_next, logp_next = sample_tanh_gaussian(k_next, *nets.actor.apply(params["actor"], s_next))
    s_next_targ = features(nets, state.target_params.get("encoder"), batch.next_obs, scale)
    q_next = jnp.min(nets.critic.apply(state.target_params["critic"], s_next_targ, a_next), axis=0)
    y = jax.lax.stop_gradient(td_target(batch.reward, batch.terminated, q_next, logp_next, alpha, hp.gamma))

    def critic_loss_fn(cp):
        q = nets.critic.apply(cp["critic"], features(nets, cp.get("encoder"), batch.obs, scale), batch.action)
        return critic_loss(q, y), q

    critic_keys = tuple(state.target_params)
    cp = {k: params[k] for k in critic_keys}
    (c_loss, q), grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(cp)
    cp, opt_state["critic"] = _adam_step(cp, grads, opt_state["critic"], hp.critic_lr)
    params.update(cp)

    s = jax.lax.stop_gradient(features(nets, params.get("encoder"), batch.obs, scale))

    def actor_loss_fn(ap):
        a, logp = sample_tanh_gaussian(k_pi, *nets.actor.apply(ap, s))
        q_pi = jnp.min(nets.critic.apply(params["critic"], s, a), axis=0)
        return actor_loss(logp, q_pi, alpha), logp

    (a_loss, logp), grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(params["actor"])
    params["actor"], opt_state["actor"] = _adam_step(params["actor"], grads, opt_state["actor"], hp.actor_lr)

    al_loss, g_alpha = jax.value_and_grad(alpha_loss)(state.log_alpha, logp, state.target_entropy)
    log_alpha, opt_state["alpha"] = _adam_step(state.log_alpha, g_alpha, opt_state["alpha"], hp.alpha_lr)

    metrics = {
        "critic_loss": c_loss,
        "actor_loss": a_loss,
        "alpha_loss": al_loss,
        "alpha": alpha,
        "entropy": -jnp.mean(logp),
        "q_mean": jnp.mean(q),
        "target_q_mean": jnp.mean(y),
    }

    if nets.encoder is not None:
        # the state as the actor sees it (standardised with normalize_state), so each entry counts alike
        x_state = batch.obs["state"] if scale is None else (batch.obs["state"] - scale[0]) / scale[1]

        def ae_loss_fn(aep):
            z = nets.encoder.apply(aep["encoder"], batch.obs["image"])
            loss, aux = latent_reconstruction_loss(nets.decoder, aep["decoder"], z, batch.obs["image"], hp.lambda_z)
            state_loss = jnp.mean((nets.state_head.apply(aep["state_head"], z) - x_state) ** 2)
            aux = {**aux, "state_prediction_loss": state_loss}
            loss = loss + hp.state_prediction * state_loss
            if nets.error_head is not None:
                error_loss = jnp.mean((nets.error_head.apply(aep["error_head"], z) - batch.label) ** 2)
                loss, aux = loss + state.config.error_prediction * error_loss, {**aux, "error_prediction_loss": error_loss}
            return loss, aux

        aep = _ae_params(params)
        (_, ae_aux), grads = jax.value_and_grad(ae_loss_fn, has_aux=True)(aep)
        # L2 weight decay on the decoder, added to its gradient as in RAE (torch Adam weight_decay).
        grads["decoder"] = jax.tree.map(
            lambda g, p: g + hp.decoder_weight_decay * p, grads["decoder"], aep["decoder"]
        )
        aep, opt_state["ae"] = _adam_step(aep, grads, opt_state["ae"], hp.ae_lr)
        params.update(aep)
        metrics.update(ae_aux)

    target_params = polyak(state.target_params, {k: params[k] for k in critic_keys}, hp.tau)
    new_state = state.replace(
        params=params,
        target_params=target_params,
        opt_state=opt_state,
        log_alpha=log_alpha,
        step=state.step + 1,
    )
    return new_state, metrics


def update_from_buffer(
    state: SacState, buffer: replay.ReplayBuffer, key: jax.Array, n_updates: int, unroll: int = 1
) -> tuple[SacState, dict[str, jax.Array]]:
    """`n_updates` gradient steps, each on a fresh batch of `config.batch_size` from `buffer`.

    Returns the new state and the metrics averaged over the steps. `unroll` is passed to
    `lax.scan`: image agents with strided convolutions on the CPU want unroll = n_updates, as
    XLA:CPU runs convolutions in a loop body slowly (BENCHMARKS.md, "Convolutions inside a scan
    on the CPU"); GPUs need no unrolling.
    """
    if int(n_updates) < 1:
        raise ValueError(f"n_updates must be >= 1, got {n_updates}")

    def body(st, k):
        k_sample, k_update = jax.random.split(k)
        return update(st, replay.sample(buffer, k_sample, st.config.batch_size), k_update)

    state, metrics = jax.lax.scan(body, state, jax.random.split(key, int(n_updates)), unroll=int(unroll))
    return state, jax.tree.map(jnp.mean, metrics)
