"""The released code's per-pair motion fit, kept as the baseline the batched core is measured against.

One ``scipy.optimize.minimize`` (BFGS) per pair, from zero, on the unsquared
residual norm of the bird's-eye points: the loop the paper names as its
bottleneck.  `fit_speed.py` compares it with `core.fit_se2` on synthetic
pairs, `pipeline_speed.py` inside the whole tracker (`scipy_fit`, passed as
the ``fit`` of `tracking.fusion.fuse`).
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from motsfusion_jax.core import MIN_POINTS, SE2


def pose_matrix(pose: np.ndarray) -> np.ndarray:
    """The 2x3 matrix of a pose vector ``(x, z, theta)`` acting on ``(x, z, 1)``."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.array([[c, -s, pose[0]], [s, c, pose[1]]])


def baseline_fit(src: np.ndarray, dst: np.ndarray, norm_ord=None, whiten: np.ndarray | None = None) -> np.ndarray:
    """The released per-pair fit of bird's-eye points (n, 2): the pose ``(x, z, theta)``.

    ``norm_ord=None`` is the Frobenius (L2) norm of all residuals; the
    released code writes ``np.linalg.norm(r, 2)`` on the (n, 2) residual
    matrix, which NumPy evaluates as the spectral norm (``norm_ord=2``).
    ``whiten`` (n, 2, 2), with ``whiten^T whiten`` a point's information
    matrix, whitens each residual first (what ``core.fit_se2(information=...)``
    minimises; not in the released code).
    """
    homog = np.column_stack([src, np.ones(len(src))])

    def objective(pose):
        r = homog @ pose_matrix(pose).T - dst
        return np.linalg.norm(r if whiten is None else np.einsum("nij,nj->ni", whiten, r), norm_ord)

    return scipy.optimize.minimize(objective, np.zeros(3)).x


def baseline_fit_pairs(src: np.ndarray, dst: np.ndarray, valid: np.ndarray,
                       information: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """`baseline_fit` over padded pairs (p, m, 3), one Python iteration each.

    ``information`` (p, m, 2, 2): per-point information matrices, as for
    ``core.fit_se2``.  Returns the fields the tracker reads from `core.Se2Fit`
    (``xi`` as se(2) exponential coordinates, ``rms``, ``residual_norm``,
    ``reduced_chi2``, ``num_points``, ``valid``; ``covariance`` zeros: the
    released code has none).
    """
    p = src.shape[0]
    poses = np.zeros((p, 3))
    rms = np.zeros(p)
    norm = np.zeros(p)
    chi2 = np.zeros(p)
    n = valid.sum(axis=1)
    ok = n >= MIN_POINTS
    for k in np.flatnonzero(ok):
        a = src[k][valid[k]][:, [0, 2]].astype(np.float64)
        b = dst[k][valid[k]][:, [0, 2]].astype(np.float64)
        info = None if information is None else information[k][valid[k]].astype(np.float64)
        whiten = None if info is None else np.linalg.cholesky(info).transpose(0, 2, 1)
        poses[k] = baseline_fit(a, b, whiten=whiten)
        r = np.column_stack([a, np.ones(len(a))]) @ pose_matrix(poses[k]).T - b
        sq = np.sum(r * r, axis=1)
        norm[k] = np.sqrt(sq.sum())
        rms[k] = np.sqrt(sq.mean())
        whitened = sq if info is None else np.einsum("ni,nij,nj->n", r, info, r)
        chi2[k] = whitened.sum() / max(2 * len(a) - 3, 1)
    xi = np.array(SE2.from_pose(poses).log())
    xi[~ok] = 0.0
    return {"xi": xi, "rms": rms, "residual_norm": norm, "reduced_chi2": chi2, "num_points": n,
            "covariance": np.zeros((p, 3, 3)), "valid": ok}


def scipy_fit(src: np.ndarray, dst: np.ndarray, valid: np.ndarray, information: np.ndarray | None = None,
              config=None):
    """`baseline_fit_pairs` in the shape of `tracking.fusion.fuse`'s ``fit`` argument: a `core.Se2Fit` (no robust
    loss; ``converged`` where valid: scipy's BFGS reports no per-pair test the tracker reads)."""
    from motsfusion_jax.core import Se2Fit

    if config is not None and config.robust is not None:
        raise ValueError("the released per-pair fit has no robust loss")
    f = baseline_fit_pairs(src, dst, valid, information)
    return Se2Fit(f["xi"], f["rms"], f["residual_norm"], f["reduced_chi2"], f["num_points"], f["covariance"], f["valid"], f["valid"])
