"""A learned motion prior: a small network that corrects the constant-turn extrapolation and its uncertainty.

`LearnedPrior` is a `motion_model.MotionModel`.  ``summarise`` reduces an end's
trusted steps to the constant-turn step (their median) and a feature vector
(`FEATURES`: speed, turn rate, how many steps and how much they scatter, their
trend, the size and shape of the centre's covariance, the class).  ``predict``
feeds the features and the direction (forward or back) to an MLP whose six
outputs adjust the paper's model:

* the speed and the turn rate of the repeated step are scaled
  (``exp(out[0])`` and ``1 + out[1]``): the path is still a constant-turn path,
  with a learned amount of shrinkage for short or scattered regions;
* the predicted centre's covariance grows along and across the direction of
  motion separately, ``(k sigma)^2 + rho k`` on each axis, with ``sigma`` and
  ``rho`` per end from the network (``out[2:4]`` and ``out[4:6]``).

The last layer starts at zero, so an untrained prior predicts what
`ConstantTurn(process_noise)` predicts (up to the tiny initial ``rho``).  An end
without a trusted region stays in place with the covariance growing by
``(k process_noise)^2``, as in `ConstantTurn`: the network is trained only on
moving ends.  Everything is pure JAX: ``jax.grad`` of a loss on the
predictions (or on `motion_model.candidate_distances`) reaches the weights.

`tracking.motion_files` saves a prior (its sizes and how it was trained in a JSON header line, then
equinox's serialised leaves) and loads it back.
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from .motion import constant_turn_path
from .motion_model import MotionState, Prediction, grown_covariance, masked_median
from .settings import PROCESS_NOISE

FEATURES = (
    "speed",  # metres per frame of the median step
    "turn",  # radians per frame of the median step, x 20
    "log_steps",  # log(1 + number of trusted steps)
    "scatter_along",  # std of the steps' displacement along the median direction, m/frame
    "scatter_across",  # and across it
    "scatter_turn",  # std of the turns, x 20
    "trend_speed",  # least-squares slope of the speed over the steps (time order), m/frame per step, x 10
    "trend_turn",  # and of the turn, x 200
    "log_sigma",  # log of the centre's standard deviation (mean of the two axes)
    "elongation",  # log of the covariance's axis ratio
    "car",  # class one-hot
    "pedestrian",
)
OUTPUTS = 6


def _safe_norm(v, eps=1e-6):
    sq = jnp.sum(v**2, axis=-1)
    ok = sq > eps**2
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0), ok


def _direction(d):
    """Unit vector of each (x, z) displacement; (1, 0) where it is (nearly) zero."""
    n, ok = _safe_norm(d)
    unit = d / jnp.where(ok, n, 1.0)[..., None]
    return jnp.where(ok[..., None], unit, jnp.array([1.0, 0.0], d.dtype))


def end_features(steps, valid, covariance, class_id) -> Float[Array, "*ends f"]:
    """The `FEATURES` of every end (leading dimensions: the ends)."""
    dtype = steps.dtype
    w = valid.astype(dtype)
    n = jnp.sum(w, axis=-1)
    safe_n = jnp.maximum(n, 1.0)
    median = masked_median(steps, valid)
    speed, _ = _safe_norm(median[..., :2])
    u = _direction(median[..., :2])
    along = jnp.sum(steps[..., :2] * u[..., None, :], axis=-1)
    across = steps[..., 1] * u[..., None, 0] - steps[..., 0] * u[..., None, 1]

    def std(x):
        mean = jnp.sum(w * x, axis=-1) / safe_n
        return jnp.sqrt(jnp.sum(w * (x - mean[..., None]) ** 2, axis=-1) / safe_n + 1e-12)

    def slope(x):
        t = jnp.cumsum(w, axis=-1)
        tm = jnp.sum(w * t, axis=-1) / safe_n
        xm = jnp.sum(w * x, axis=-1) / safe_n
        var = jnp.sum(w * (t - tm[..., None]) ** 2, axis=-1)
        cov = jnp.sum(w * (t - tm[..., None]) * (x - xm[..., None]), axis=-1)
        return cov / jnp.maximum(var, 1.0)

    a, b, c = covariance[..., 0, 0], covariance[..., 1, 1], covariance[..., 0, 1]
    mean_var = 0.5 * (a + b)
    root = jnp.sqrt(0.25 * (a - b) ** 2 + c**2 + 1e-12)
    big, small = mean_var + root, jnp.maximum(mean_var - root, 1e-6)
    cls = jnp.asarray(class_id)
    return jnp.stack([
        speed,
        20.0 * median[..., 2],
        jnp.log1p(n),
        std(along),
        std(across),
        20.0 * std(steps[..., 2]),
        10.0 * slope(along),
        200.0 * slope(steps[..., 2]),
        0.25 * jnp.log(jnp.maximum(a * b - c**2, 1e-12)),
        0.5 * jnp.log(big / small),
        (cls == 1).astype(dtype),
        (cls == 2).astype(dtype),
    ], axis=-1)


class LearnedPrior(eqx.Module):
    """An MLP over `FEATURES` (and the direction) that adjusts the constant-turn step and its uncertainty growth.

    Attributes:
        mlp: the network, ``len(FEATURES) + 1`` inputs, `OUTPUTS` outputs.
        process_noise: metres per frame of the unadjusted growth (and of ends without a trusted region).
        info: how the prior was made (sizes, training command and data), as JSON text; not a parameter.
    """

    mlp: eqx.nn.MLP
    process_noise: float = eqx.field(static=True, default=PROCESS_NOISE)
    info: str = eqx.field(static=True, default="{}")

    @property
    def details(self) -> dict:
        """`info` read back."""
        return json.loads(self.info)

    def summarise(self, steps, valid, centre, covariance, class_id=None) -> MotionState:
        class_id = jnp.zeros(centre.shape[:-1], jnp.int32) if class_id is None else class_id
        step = masked_median(steps, valid)
        features = end_features(steps, valid, covariance, class_id)
        return MotionState(centre, covariance, step, jnp.any(valid, axis=-1), features)

    def outputs(self, features, backward: bool):
        """The network's six outputs for every end."""
        flag = jnp.full(features.shape[:-1] + (1,), 1.0 if backward else -1.0, features.dtype)
        x = jnp.concatenate([features, flag], axis=-1)
        flat = x.reshape(-1, x.shape[-1])
        return jax.vmap(self.mlp)(flat).reshape(x.shape[:-1] + (OUTPUTS,))

    def predict(self, state: MotionState, k, backward: bool) -> Prediction:
        features = state.features
        if features is None or features.shape[-1] != len(FEATURES):
            features = jnp.zeros(state.centre.shape[:-1] + (len(FEATURES),), state.centre.dtype)
        out = self.outputs(features, backward)
        gain = jnp.exp(jnp.clip(out[..., 0], -3.0, 1.0))
        step = jnp.concatenate([state.step[..., :2] * gain[..., None], (state.step[..., 2] * (1.0 + out[..., 1]))[..., None]], -1)
        path, turns = constant_turn_path(step, state.centre, k, backward)
        kf = k.astype(state.centre.dtype)
        sigma = self.process_noise * jnp.exp(jnp.clip(out[..., 2:4], -5.0, 3.0))  # (*ends, 2): along, across
        rho = jax.nn.softplus(out[..., 4:6])
        var = (kf[:, None] * sigma[..., None, :]) ** 2 + kf[:, None] * rho[..., None, :]  # (*ends, K, 2)
        u = _direction(state.step[..., :2])
        basis = jnp.stack([u, jnp.stack([-u[..., 1], u[..., 0]], -1)], -1)  # columns: along, across
        grown = jnp.einsum("...ij,...kj,...lj->...kil", basis, var, basis)
        moving = state.moving
        still = jnp.broadcast_to(state.centre[..., None, :], path.shape)
        centres = jnp.where(moving[..., None, None], path, still)
        turns = jnp.where(moving[..., None], turns, 0.0)
        fixed = grown_covariance(state.covariance, k, self.process_noise)
        covariances = jnp.where(moving[..., None, None, None], state.covariance[..., None, :, :] + grown, fixed)
        return Prediction(centres, turns, covariances)


def new_prior(key: PRNGKeyArray, width: int = 32, depth: int = 2, process_noise: float = PROCESS_NOISE,
              info: dict | None = None) -> LearnedPrior:
    """An untrained prior (it predicts what ``ConstantTurn(process_noise)`` predicts)."""
    # float32 whatever JAX's default: the file format, and the precision of the tracker's arrays
    mlp = eqx.nn.MLP(len(FEATURES) + 1, OUTPUTS, width, depth, activation=jax.nn.tanh, dtype=jnp.float32, key=key)
    last = mlp.layers[-1]
    bias = jnp.zeros(OUTPUTS, jnp.float32).at[4:6].set(-8.0)  # rho starts near zero
    mlp = eqx.tree_at(lambda m: (m.layers[-1].weight, m.layers[-1].bias), mlp, (jnp.zeros_like(last.weight), bias))
    return LearnedPrior(mlp, float(process_noise), json.dumps(dict(info or {}, width=width, depth=depth), sort_keys=True))
