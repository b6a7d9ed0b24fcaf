"""How well a motion model predicts where tracklet ends go, against the simple baselines (``eval-prior``).

On a set of `PriorSamples` (tracklet ends of replayed sequences with their true futures): the model's
final displacement error and NLL at fixed horizons (`training.prediction_errors`), beside three
baselines whose noise is chosen on a set of samples by the same capped NLL (``fit_on``): the paper's
constant turn, the straight line (constant turn with the turn left out) and a constant-velocity Kalman
filter over each end's measured centres.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..core.motion_model import ConstantTurn, MotionModel
from .data import PriorSamples
from .training import gaussian_nll, prediction_errors, predictions, soft_cap

#: the baselines' noise grids (metres per frame; the Kalman filter's acceleration and measurement scale)
CT_NOISE = (0.05, 0.1, 0.2, 0.3, 0.5, 0.8)
KF_ACCEL = (0.003, 0.01, 0.03, 0.1, 0.3)
KF_MEAS = (0.5, 1.0, 2.0)


def kalman_predictions(samples, accel: float, meas: float):
    """Constant-velocity Kalman filter over each end's history, then predicted 1 .. H frames on."""
    n, horizon = len(samples), samples.targets.shape[1]
    F = np.eye(4)
    F[0, 2] = F[1, 3] = 1.0
    Q = accel**2 * np.block([[np.eye(2) / 3, np.eye(2) / 2], [np.eye(2) / 2, np.eye(2)]])
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    R = meas * samples.covariance
    x = np.zeros((n, 4))
    P = np.tile(np.diag([100.0, 100.0, 4.0, 4.0]), (n, 1, 1))
    started = np.zeros(n, bool)
    for t in range(samples.history.shape[1]):
        z = samples.history[:, t].astype(np.float64)
        seen = np.all(np.isfinite(z), axis=1)
        x = np.where(started[:, None], x @ F.T, x)
        P = np.where(started[:, None, None], F @ P @ F.T + Q, P)
        first = seen & ~started
        x[first, :2] = z[first]
        upd = seen & started
        if upd.any():
            S = H @ P[upd] @ H.T + R[upd]
            K = P[upd] @ H.T @ np.linalg.inv(S)
            x[upd] = x[upd] + np.einsum("nij,nj->ni", K, z[upd] - x[upd, :2])
            P[upd] = (np.eye(4) - K @ H) @ P[upd]
        started |= seen
    # the filter ends at the end's last measured centre; predictions start from the end's own centre
    x[:, :2] = samples.centre
    centres = np.zeros((n, horizon, 2))
    covariances = np.zeros((n, horizon, 2, 2))
    for k in range(horizon):
        x = x @ F.T
        P = F @ P @ F.T + Q
        centres[:, k] = x[:, :2]
        covariances[:, k] = P[:, :2, :2]
    return centres, covariances


def mean_nll(centres, covariances, samples) -> float:
    """The training criterion of the priors (each entry's NLL softly capped at 10 nats), per entry."""
    nll = soft_cap(gaussian_nll(jnp.asarray(centres), jnp.asarray(covariances), jnp.asarray(samples.targets),
                                jnp.asarray(samples.target_valid)), 10.0)
    return float(np.where(samples.target_valid, np.asarray(nll), 0.0).sum() / max(samples.target_valid.sum(), 1))


def baselines(samples: PriorSamples, fit_on: PriorSamples) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The three baselines' predictions on ``samples``, each with the noise of its grid that fits ``fit_on`` best."""
    turn = min(CT_NOISE, key=lambda q: mean_nll(*predictions(ConstantTurn(q, 1.0), fit_on), fit_on))
    line = min(CT_NOISE, key=lambda q: mean_nll(*predictions(ConstantTurn(q, 0.0), fit_on), fit_on))
    accel, meas = min(((a, m) for a in KF_ACCEL for m in KF_MEAS), key=lambda am: mean_nll(*kalman_predictions(fit_on, *am), fit_on))
    return {f"constant turn ({turn:g} m/frame)": predictions(ConstantTurn(turn, 1.0), samples),
            f"straight line ({line:g} m/frame)": predictions(ConstantTurn(line, 0.0), samples),
            f"Kalman CV (accel {accel:g}, meas x{meas:g})": kalman_predictions(samples, accel, meas)}


def compare(model: MotionModel, name: str, samples: PriorSamples, fit_on: PriorSamples | None = None,
            horizons=(5, 10, 20)) -> dict[str, dict]:
    """`prediction_errors` of ``model`` and of the baselines (fitted on ``fit_on``, default ``samples``) on ``samples``."""
    rows = {name: predictions(model, samples), **baselines(samples, samples if fit_on is None else fit_on)}
    return {k: prediction_errors(*v, samples, horizons) for k, v in rows.items()}


def comparison_table(errors: dict[str, dict]) -> str:
    """`compare`'s numbers as the table ``eval-prior`` prints: FDE (m) / NLL per class and horizon."""
    first = next(iter(errors.values()))
    cols = [(cls, h) for cls in first for h in first[cls]]
    head = f"{'model':<40}" + "".join(f"{cls[:3]} {h:>2}: FDE / NLL".rjust(22) for cls, h in cols)
    ends = f"{'(ends)':<40}" + "".join(f"{first[cls][h]['ends']:>22d}" for cls, h in cols)
    lines = [head, ends]
    for model, e in errors.items():
        lines.append(f"{model[:39]:<40}" + "".join(f"{e[cls][h]['fde']:>12.2f} / {e[cls][h]['nll']:>6.2f}" for cls, h in cols))
    return "\n".join(lines)
