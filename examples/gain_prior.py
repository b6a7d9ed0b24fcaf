"""A motion model of your own, trained by `train-prior --model examples/gain_prior.py --out gain.eqx` and
used by `track --motion-model gain.eqx`: the paper's constant turn with a learned speed gain, a learned
turn damping and a learned uncertainty growth per class (car, pedestrian)."""

import equinox as eqx
import jax.numpy as jnp

from motsfusion_jax.core.motion import constant_turn_path
from motsfusion_jax.core.motion_model import MotionState, Prediction, masked_median


class GainTurn(eqx.Module):
    log_gain: jnp.ndarray  # (3,): per class id 0 (unknown), 1 car, 2 pedestrian
    turn_weight: jnp.ndarray  # (3,)
    log_noise: jnp.ndarray  # (3,): log metres per frame of uncertainty growth

    def summarise(self, steps, valid, centre, covariance, class_id=None):
        cls = jnp.zeros(centre.shape[:-1], jnp.int32) if class_id is None else class_id
        moving = jnp.any(valid, axis=-1)
        return MotionState(centre, covariance, masked_median(steps, valid), moving, cls[..., None].astype(centre.dtype))

    def predict(self, state, k, backward):
        cls = state.features[..., 0].astype(jnp.int32)
        gain = jnp.exp(self.log_gain[cls])
        step = state.step * jnp.stack([gain, gain, self.turn_weight[cls]], -1)  # zero steps where not moving
        centres, turns = constant_turn_path(step, state.centre, k, backward)
        var = (k.astype(centres.dtype) * jnp.exp(self.log_noise[cls])[..., None]) ** 2  # (*ends, K)
        covariances = state.covariance[..., None, :, :] + var[..., None, None] * jnp.eye(2)
        return Prediction(centres, turns, covariances)

    # optional: def loss(model, state, targets, mask, backward) -> (summed loss, entries), at module level;
    # without one train-prior minimises each (end, frame)'s Gaussian NLL, softly capped


def motion_model(config):
    noise = jnp.full(3, jnp.log(config.process_noise), jnp.float32)
    return GainTurn(jnp.zeros(3, jnp.float32), jnp.ones(3, jnp.float32), noise)
