"""Training a `core.learned_prior.LearnedPrior` on `prior.data.PriorSamples` (docs/motion_prior.md).

The loss is the Gaussian negative log-likelihood of the true centres
1 .. horizon frames away under the prior's predicted centre and covariance,
averaged over every labelled (end, frame) entry, each entry softly capped at
``TrainConfig.nll_cap`` nats (``cap tanh(nll / cap)``): a handful of wrong
fits (a two-step trusted region at 3 m per frame on a parked car) would
otherwise decide both the fit and the epoch that is kept.  Optionally a second term
trains on the merge decision itself: for every candidate pair of moving ends
the average Mahalanobis distance of `core.motion_model.candidate_distances`
(the scoring merging uses) should be under the class's merge threshold by a
margin for pairs of the same object and over it by the margin otherwise
(a squared hinge, weight ``merge_weight``).

The summary of an end does not depend on the prior's weights, so every
end is summarised once; each optimiser step (optax AdamW on minibatches of
ends) then only predicts.  The weights of the epoch with the lowest
validation loss are kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..core.learned_prior import new_prior
from ..core.motion import inverse_quadratic
from ..core.motion_model import MotionModel, MotionState, candidate_distances
from ..host.formats.mots import CAR
from ..tracking.config import MergeConfig
from .data import PriorSamples

LOG_2PI = math.log(2 * math.pi)


def summarise(model: MotionModel, samples: PriorSamples) -> MotionState:
    """Every sample's `MotionState` under ``model``, one call."""
    from ..core.motion_model import summarise_ends

    return summarise_ends(model, jnp.asarray(samples.steps, jnp.float32), jnp.asarray(samples.valid),
                          jnp.asarray(samples.centre, jnp.float32), jnp.asarray(samples.covariance, jnp.float32),
                          jnp.asarray(samples.class_id, jnp.int32))


def _rows(state: MotionState, rows) -> MotionState:
    return jax.tree_util.tree_map(lambda x: x[rows], state)


def gaussian_nll(centres, covariances, targets, mask):
    """Per-entry negative log-likelihood of 2D targets; zero where ``mask`` is False."""
    q, det = inverse_quadratic(targets - centres, covariances)
    nll = 0.5 * (q + jnp.log(det)) + LOG_2PI
    return jnp.where(mask, nll, 0.0)


def soft_cap(nll, cap):
    """``cap tanh(nll / cap)``: the NLL itself where small, never above ``cap`` (no cap when None)."""
    return nll if cap is None else cap * jnp.tanh(nll / cap)


def prediction_nll(model: MotionModel, state: MotionState, targets, mask, backward: bool, cap=None):
    """Summed (softly capped) NLL and entry count of one direction's ends."""
    horizon = targets.shape[-2]
    pred = model.predict(state, jnp.arange(1, horizon + 1), backward)
    nll = soft_cap(gaussian_nll(pred.centres, pred.covariances, targets, mask), cap)
    return jnp.sum(jnp.where(mask, nll, 0.0)), jnp.sum(mask)


@dataclass
class TrainConfig:
    """How a prior is trained (the defaults made the shipped prior)."""

    width: int = 32
    depth: int = 2
    epochs: int = 150
    batch: int = 256
    learning_rate: float = 3e-3
    weight_decay: float = 1e-3
    nll_cap: float | None = 10.0  # each entry's NLL softly capped at this many nats (None: the plain likelihood)
    merge_weight: float = 0.0  # weight of the merge-decision loss (0: likelihood only)
    margin: float = 0.5  # its margin around the merge threshold (Mahalanobis units)
    seed: int = 0
    merge: MergeConfig = field(default_factory=MergeConfig)


@dataclass
class TrainResult:
    prior: MotionModel  # the trained model (a `LearnedPrior` from `train_prior`)
    train_loss: list[float]  # per epoch, capped NLL per entry (the merge term excluded)
    val_loss: list[float]  # per epoch, the same on the validation samples; empty without them
    best_epoch: int


def _split(samples: PriorSamples):
    """Host arrays of the forward (tracklet ends) and backward (starts) samples."""
    return {backward: np.flatnonzero(samples.backward == backward) for backward in (False, True)}


def _loss_terms(model, states, targets, mask, rows_of, pairs, pair_keep, gaps, same, thresholds, config: TrainConfig,
                loss=None):
    """(the loss, its prediction part); ``rows_of[backward] = (rows, keep)``, padded minibatch rows and which are
    real; ``loss(model, state, targets, mask, backward) -> (sum, count)`` replaces the capped NLL where given."""
    total, count = 0.0, 0.0
    for backward in (False, True):
        rows, keep = rows_of[backward]
        args = (model, _rows(states, rows), targets[rows], mask[rows] & keep[:, None], backward)
        s, n = loss(*args) if loss is not None else prediction_nll(*args, config.nll_cap)
        total, count = total + s, count + n
    nll = total / jnp.maximum(count, 1.0)
    if config.merge_weight == 0.0 or pairs.shape[0] == 0:
        return nll, nll
    dist, _ = candidate_distances(model, _rows(states, pairs[:, 0]), _rows(states, pairs[:, 1]), gaps,
                                  config.merge.max_gap + 1)
    d = jnp.minimum(dist, 1e3)
    hinge = jnp.where(same, jax.nn.relu(d - (thresholds - config.margin)), jax.nn.relu((thresholds + config.margin) - d))
    merge = jnp.sum(jnp.where(pair_keep, hinge**2, 0.0)) / jnp.maximum(jnp.sum(pair_keep), 1)
    return nll + config.merge_weight * merge, nll


def evaluate(model: MotionModel, samples: PriorSamples, cap: float | None = None) -> float:
    """NLL per labelled entry of ``model`` on ``samples`` (each entry softly capped at ``cap``)."""
    states = summarise(model, samples)
    parts = _split(samples)
    total, count = 0.0, 0.0
    for backward, rows in parts.items():
        if len(rows):
            s, n = prediction_nll(model, _rows(states, rows), jnp.asarray(samples.targets[rows]),
                                  jnp.asarray(samples.target_valid[rows]), backward, cap)
            total, count = total + float(s), count + float(n)
    return total / max(count, 1.0)


def train_prior(train: PriorSamples, val: PriorSamples | None = None, config: TrainConfig | None = None,
                progress: bool = True, info: dict | None = None) -> TrainResult:
    """Fit a new built-in prior (`core.learned_prior`, ``config.width`` x ``config.depth``) to ``train``; ``val``
    (held-out sequences) picks the epoch whose weights are kept (the lowest capped NLL)."""
    config = config or TrainConfig()
    prior = new_prior(jax.random.key(config.seed), config.width, config.depth, config.merge.process_noise, info)
    return train_model(prior, train, val, config, progress=progress)


def train_model(model, train: PriorSamples, val: PriorSamples | None = None, config: TrainConfig | None = None, *,
                loss=None, progress: bool = True) -> TrainResult:
    """Fit any motion model that is an equinox module (its floating-point array leaves are the parameters) to
    ``train`` with optax AdamW, as `train_prior` fits the built-in one (``config.width``, ``depth`` and ``seed``
    aside). ``loss(model, state, targets, mask, backward)`` returns a summed loss and its entry count for one
    direction's ends (default: each (end, frame)'s Gaussian NLL, softly capped at ``config.nll_cap``); ``val``
    picks the epoch whose weights are kept, by the capped NLL."""
    from ..core.compilation import enable_compilation_cache

    enable_compilation_cache()
    import optax
    from tqdm import tqdm

    config = config or TrainConfig()
    prior = model
    states = summarise(prior, train)
    targets = jnp.asarray(train.targets, jnp.float32)
    mask = jnp.asarray(train.target_valid)
    thresholds_all = np.where(train.class_id == CAR, config.merge.threshold.car, config.merge.threshold.pedestrian)
    params, static = eqx.partition(prior, eqx.is_inexact_array)
    optimiser = optax.adamw(config.learning_rate, weight_decay=config.weight_decay)
    opt_state = optimiser.init(params)

    @eqx.filter_jit
    def step(params, opt_state, fw, bw, pairs, pair_keep, gaps, same, thresholds):
        def objective(p):
            return _loss_terms(eqx.combine(p, static), states, targets, mask, {False: fw, True: bw},
                               pairs, pair_keep, gaps, same, thresholds, config, loss)

        (value, nll), grads = jax.value_and_grad(objective, has_aux=True)(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, nll

    rng = np.random.default_rng(config.seed)
    parts = _split(train)
    n = len(train)
    batches = max(1, round(n / config.batch))
    # pairs are drawn in proportion, so each minibatch carries its share of the merge term
    pair_batch = max(1, len(train.pairs) // batches) if len(train.pairs) else 0
    train_loss, val_loss, best, best_params, best_epoch = [], [], math.inf, params, 0
    bar = tqdm(range(config.epochs), desc="training the motion model", unit="epoch", disable=not progress)
    for epoch in bar:
        order = rng.permutation(n)
        pair_order = rng.permutation(len(train.pairs)) if pair_batch else np.zeros(0, int)
        losses = []
        for b in range(batches):
            rows = np.sort(order[b::batches])
            # fixed shapes (one compilation): every minibatch padded to the same sizes, the padding masked out
            size = n // batches + 1
            fw = _padded(np.intersect1d(rows, parts[False]), size)
            bw = _padded(np.intersect1d(rows, parts[True]), size)
            if pair_batch:
                take, keep = _padded(pair_order[b * pair_batch : (b + 1) * pair_batch], pair_batch)
                pb = train.pairs[take]
                args = (jnp.asarray(pb), jnp.asarray(keep), jnp.asarray(train.gap[take], jnp.int32),
                        jnp.asarray(train.same[take]), jnp.asarray(thresholds_all[pb[:, 0]], jnp.float32))
            else:
                args = (jnp.zeros((0, 2), jnp.int32), jnp.zeros(0, bool), jnp.zeros(0, jnp.int32), jnp.zeros(0, bool),
                        jnp.zeros(0, jnp.float32))
            fw, bw = tuple(map(jnp.asarray, fw)), tuple(map(jnp.asarray, bw))
            params, opt_state, nll = step(params, opt_state, fw, bw, *args)
            losses.append(float(nll))
        train_loss.append(float(np.mean(losses)))
        if val is not None and len(val):
            v = evaluate(eqx.combine(params, static), val, config.nll_cap)
            val_loss.append(v)
            if v < best:
                best, best_params, best_epoch = v, params, epoch
            bar.set_postfix(train=f"{train_loss[-1]:.3f}", val=f"{v:.3f}")
        else:
            best_params, best_epoch = params, epoch
            bar.set_postfix(train=f"{train_loss[-1]:.3f}")
    return TrainResult(eqx.combine(best_params, static), train_loss, val_loss, best_epoch)


def _padded(rows: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``rows`` padded with row 0 up to ``size`` entries, and which entries are real."""
    out = np.zeros(size, int)
    out[: len(rows)] = rows
    return out, np.arange(size) < len(rows)


def loss_curve(result: TrainResult, path, title: str = "motion prior") -> None:
    """A PNG of the training (and validation) loss per epoch."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..host.textfile import write_bytes_atomic

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.plot(result.train_loss, label="training")
    if result.val_loss:
        ax.plot(result.val_loss, label="validation")
        ax.axvline(result.best_epoch, color="grey", ls=":", label=f"kept (epoch {result.best_epoch})")
    ax.set_xlabel("epoch")
    ax.set_ylabel("capped negative log-likelihood per (end, frame)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


def predictions(model: MotionModel, samples: PriorSamples) -> tuple[np.ndarray, np.ndarray]:
    """Every sample's predicted centres and covariances 1 .. horizon frames away: (n, H, 2), (n, H, 2, 2)."""
    horizon = samples.targets.shape[1]
    states = summarise(model, samples)
    centres = np.zeros(samples.targets.shape, np.float64)
    covariances = np.zeros(samples.targets.shape + (2,), np.float64)
    for backward, rows in _split(samples).items():
        if len(rows):
            pred = model.predict(_rows(states, rows), jnp.arange(1, horizon + 1), backward)
            centres[rows], covariances[rows] = np.asarray(pred.centres), np.asarray(pred.covariances)
    return centres, covariances


def prediction_errors(centres: np.ndarray, covariances: np.ndarray, samples: PriorSamples,
                      horizons=(5, 10, 20), cap: float | None = 10.0) -> dict[str, dict[int, dict[str, float]]]:
    """Per class (``cars``, ``pedestrians``) and horizon h: over the ends whose object is labelled h
    frames away, ``ade`` (mean error over the labelled frames 1 .. h), ``fde`` (error at h, metres),
    ``nll`` (mean NLL over frames 1 .. h, each entry softly capped at ``cap`` as in training) and
    ``ends`` (how many)."""
    err = np.hypot(*(centres - samples.targets).transpose(2, 0, 1))
    nll = np.asarray(soft_cap(gaussian_nll(jnp.asarray(centres), jnp.asarray(covariances), jnp.asarray(samples.targets),
                                           jnp.asarray(samples.target_valid)), cap))
    out: dict = {}
    for name, cls in (("cars", 1), ("pedestrians", 2)):
        out[name] = {}
        for h in horizons:
            rows = (samples.class_id == cls) & samples.target_valid[:, h - 1]
            m = samples.target_valid[rows, :h]
            count = np.maximum(m.sum(1), 1)
            out[name][h] = {
                "ends": int(rows.sum()),
                "ade": float(np.mean((err[rows, :h] * m).sum(1) / count)) if rows.any() else float("nan"),
                "fde": float(np.mean(err[rows, h - 1])) if rows.any() else float("nan"),
                "nll": float(np.mean((nll[rows, :h] * m).sum(1) / count)) if rows.any() else float("nan"),
            }
    return out
