"""The motion-model seam: how a tracklet end's motion is summarised and predicted (MOTSFusion stage 4).

A `MotionModel` has two pure, batched JAX functions:

* ``summarise(steps, valid, centre, covariance, class_id)``: from the
  object-centric steps ``(d_x, d_z, theta)`` of an end's trusted motion region
  (`se2.recentre` of each fitted transform, padded, ``valid`` marking the real
  ones), the end's bird's-eye centre, its 2x2 covariance and the object's KITTI
  MOTS class (1 car, 2 pedestrian), a `MotionState`;
* ``predict(state, k, backward)``: the centres, turns (rotation since step 0)
  and 2x2 covariances ``k`` frames ahead (or back) of that state.

Merging scores every candidate with `candidate_distances`, one jitted
function of the padded end states and the model; recovery and the online mode
pose objects along the same predictions.  A model is an equinox module, so its
array fields are parameters: ``jax.grad`` of anything computed from the
predictions (for example the summed candidate distances) flows into them.

`ConstantTurn` is the paper's model and the default: the median step of the
trusted region repeated in the object's own frame (a constant turn rate, a
straight line when the turn is zero), covariance growing by
``(k * process_noise)^2`` per axis; without a trusted region the object is
taken as stationary.  `Stationary` predicts no motion at all (an ablation).
`core.learned_prior.LearnedPrior` is a small network trained on the KITTI
replay (docs/motion_prior.md).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .motion import constant_turn_path, mahalanobis
from .settings import PROCESS_NOISE


class MotionState(eqx.Module):
    """What a model knows of each end (leading dimensions: the ends)."""

    centre: Float[Array, "*ends 2"]  # bird's-eye (x, z) centre at the end's reference frame
    covariance: Float[Array, "*ends 2 2"]  # its covariance
    step: Float[Array, "*ends 3"]  # the model's per-frame motion summary; zeros where not moving
    moving: Bool[Array, "*ends"]  # whether the end has a motion to extrapolate
    features: Float[Array, "*ends f"] | None = None  # anything else the model keeps per end (None: nothing)


class Prediction(eqx.Module):
    """A motion model's prediction of its ends at the horizons asked for (bird's-eye, world)."""

    centres: Float[Array, "*ends k 2"]
    turns: Float[Array, "*ends k"]  # the object's rotation since the end (radians)
    covariances: Float[Array, "*ends k 2 2"]


Steps = Float[Array, "*ends run 3"]  # each end's trusted object-centric steps, padded
StepsValid = Bool[Array, "*ends run"]
Centres = Float[Array, "*ends 2"]
Covariances = Float[Array, "*ends 2 2"]
ClassIds = Int[Array, "*ends"] | None
Horizons = Int[Array, " k"]  # steps ahead (or back) to predict


@runtime_checkable
class MotionModel(Protocol):
    """Summarise an end's trusted steps, and predict from the summary."""

    def summarise(self, steps: Steps, valid: StepsValid, centre: Centres, covariance: Covariances,
                  class_id: ClassIds = None) -> MotionState: ...

    def predict(self, state: MotionState, k: Horizons, backward: bool) -> Prediction: ...


def masked_median(steps, valid):
    filled = jnp.where(valid[..., None], steps, jnp.nan)
    return jnp.where(jnp.any(valid, axis=-1)[..., None], jnp.nanmedian(filled, axis=-2), 0.0)


def grown_covariance(covariance, k, noise):
    """``covariance + (k noise)^2 I`` for every k: (*ends, K, 2, 2)."""
    var = (k.astype(covariance.dtype) * noise) ** 2
    return covariance[..., None, :, :] + var[:, None, None] * jnp.eye(2, dtype=covariance.dtype)


class ConstantTurn(eqx.Module):
    """The paper's model: the median object-centric step, repeated (constant turn rate).

    Attributes (parameters):
        process_noise: metres per predicted frame added in quadrature to the
            centre's standard deviation on each axis.
        turn_weight: scales the extrapolated turn rate (0: straight lines).
    """

    process_noise: Float[Array, ""] | float = PROCESS_NOISE
    turn_weight: Float[Array, ""] | float = 1.0

    def summarise(self, steps: Steps, valid: StepsValid, centre: Centres, covariance: Covariances,
                  class_id: ClassIds = None) -> MotionState:
        step = masked_median(steps, valid)
        step = step.at[..., 2].multiply(self.turn_weight)
        return MotionState(centre, covariance, step, jnp.any(valid, axis=-1))

    def predict(self, state: MotionState, k: Horizons, backward: bool) -> Prediction:
        path, turns = constant_turn_path(state.step, state.centre, k, backward)
        still = jnp.broadcast_to(state.centre[..., None, :], path.shape)
        moving = state.moving[..., None]
        centres = jnp.where(moving[..., None], path, still)
        turns = jnp.where(moving, turns, 0.0)
        return Prediction(centres, turns, grown_covariance(state.covariance, k, self.process_noise))


class Stationary(eqx.Module):
    """Every object stays where it was last seen; the covariance grows as in `ConstantTurn`."""

    process_noise: Float[Array, ""] | float = PROCESS_NOISE

    def summarise(self, steps: Steps, valid: StepsValid, centre: Centres, covariance: Covariances,
                  class_id: ClassIds = None) -> MotionState:
        zeros = jnp.zeros(centre.shape[:-1] + (3,), centre.dtype)
        return MotionState(centre, covariance, zeros, jnp.zeros(centre.shape[:-1], bool))

    def predict(self, state: MotionState, k: Horizons, backward: bool) -> Prediction:
        centres = jnp.broadcast_to(state.centre[..., None, :], state.centre.shape[:-1] + (k.shape[0], 2))
        turns = jnp.zeros(centres.shape[:-1], centres.dtype)
        return Prediction(centres, turns, grown_covariance(state.covariance, k, self.process_noise))


@eqx.filter_jit
def summarise_ends(model: MotionModel, steps, valid, centre, covariance, class_id) -> MotionState:
    """`MotionModel.summarise` of every end, one compiled call."""
    return model.summarise(steps, valid, centre, covariance, class_id)


@eqx.filter_jit
def predict_ends(model: MotionModel, state: MotionState, steps: int, backward: bool) -> Prediction:
    """Predictions of every end for ``0 .. steps`` frames, one compiled call."""
    return model.predict(state, jnp.arange(steps + 1), backward)


def candidate_distances(
    model: MotionModel, earlier: MotionState, later: MotionState, gap: Int[Array, " c"], steps: int, later_moves: bool = True
) -> tuple[Float[Array, " c"], Int[Array, " c"]]:
    """Average Mahalanobis distance of every candidate (earlier end, later start), and which sides moved.

    Over the frames of the gap ``g``: with both sides moving, the earlier end
    predicted ``j`` frames forward against the later start predicted ``g - j``
    frames back, averaged over ``j = 0 .. g``; with one side moving, that side
    predicted over the whole gap against the other's measured end; with
    neither, the earlier end held in place (its covariance growing) against
    the later start.  ``later_moves=False`` treats every later start as
    without motion (the online variant).  Gaps outside ``1 .. steps`` get an
    infinite distance.  The second output is 0 (both), 1 (earlier only),
    2 (later only) or 3 (stationary).  Differentiable in the model and states.
    """
    return _candidate_distances(model, earlier, later, jnp.asarray(gap, jnp.int32), steps, later_moves)


@eqx.filter_jit
def _candidate_distances(model, earlier, later, gap, steps, later_moves):
    k = jnp.arange(steps + 1)
    fa = model.predict(earlier, k, False)
    fb = model.predict(later, k, True)
    a_moves = earlier.moving
    b_moves = later.moving & later_moves
    both = a_moves & b_moves
    g = jnp.clip(gap, 0, steps)
    # both moving: a at j, b at g - j, j = 0 .. g
    j = k[None, :]
    take = lambda pred, idx: jax.tree_util.tree_map(
        lambda x: jnp.take_along_axis(x, idx.reshape(idx.shape + (1,) * (x.ndim - 2)), axis=1), pred
    )
    back = jnp.clip(g[:, None] - j, 0, steps)
    pa, pb = take(fa, jnp.broadcast_to(j, back.shape)), take(fb, back)
    d_all = mahalanobis(pa.centres, pa.covariances, pb.centres, pb.covariances)  # (c, K)
    in_gap = j <= g[:, None]
    d_both = jnp.sum(jnp.where(in_gap, d_all, 0.0), axis=1) / (g + 1).astype(d_all.dtype)
    # one side: the moving side (else the earlier one) over the whole gap, the other at 0
    ia = jnp.where(b_moves & ~a_moves, 0, g)[:, None]
    ib = jnp.where(b_moves & ~a_moves, g, 0)[:, None]
    qa, qb = take(fa, ia), take(fb, ib)
    d_one = mahalanobis(qa.centres[:, 0], qa.covariances[:, 0], qb.centres[:, 0], qb.covariances[:, 0])
    dist = jnp.where(both, d_both, d_one)
    dist = jnp.where((gap >= 1) & (gap <= steps), dist, jnp.inf)
    kind = jnp.where(both, 0, jnp.where(a_moves, 1, jnp.where(b_moves, 2, 3)))
    return dist, kind


MOTION_MODELS = {
    "constant-turn": lambda config: ConstantTurn(config.process_noise, config.turn_weight),
    "stationary": lambda config: Stationary(config.process_noise),
}
