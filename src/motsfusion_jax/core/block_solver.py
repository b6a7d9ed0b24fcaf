"""A lineax solver for operators that are block-diagonal over a batch of 3-vectors.

A batch of independent se(2) fits is one least-squares problem in the
stacked unknowns ``xi`` of shape ``(pairs, 3)``: pair b's residuals depend on
``xi[b]`` alone, so the Jacobian is block-diagonal with one ``m x 3`` block per
pair.  Three Jacobian-vector products, each with the k-th unit vector in every
pair at once, return column k of every block.  The least-squares step then
reduces to one 3x3 normal-equation solve per pair, done in closed form.

The same structure holds for the Hessian that optimistix's implicit adjoint
solves with when differentiating through the fit, so this solver serves both.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Float

from .linalg3 import solve_spd3

# Relative Levenberg damping of each 3x3 normal matrix, in units of the dtype's
# machine epsilon.  It keeps empty blocks (pairs without points: all-zero
# Jacobian) and rank-deficient ones finite, with a zero step, while changing
# well-posed solves only at rounding level (1e-6 in float32, 2e-15 in float64),
# so derivatives through the solve stay exact.
_DAMPING_EPS = 10.0


def block_columns(mv, batch: int, dtype) -> Float[Array, "batch rows 3"]:
    """All ``rows x 3`` blocks of a block-diagonal linear map ``(batch, 3) -> (batch, ...)``."""
    cols = []
    for k in range(3):
        e_k = jnp.zeros((batch, 3), dtype).at[:, k].set(1.0)
        cols.append(mv(e_k).reshape(batch, -1))
    return jnp.stack(cols, axis=-1)


def add_damping(sym: Float[Array, "batch 3 3"]) -> Float[Array, "batch 3 3"]:
    """``sym + lambda I`` per block, lambda relative to the block's scale."""
    scale = jnp.abs(jnp.trace(sym, axis1=-2, axis2=-1)) / 3.0
    info = jnp.finfo(sym.dtype)
    lam = _DAMPING_EPS * info.eps * scale + 1e3 * info.tiny
    return sym + lam[:, None, None] * jnp.eye(3, dtype=sym.dtype)


def damped_normal_matrix(blocks: Float[Array, "batch rows 3"]) -> Float[Array, "batch 3 3"]:
    """``A^T A + lambda I`` per block (see `add_damping`)."""
    return add_damping(jnp.einsum("bmi,bmj->bij", blocks, blocks))


class _BlockState(eqx.Module):
    blocks: Float[Array, "batch rows 3"]
    normal: Float[Array, "batch 3 3"]
    in_shape: tuple[int, ...] = eqx.field(static=True)
    out_shape: tuple[int, ...] = eqx.field(static=True)
    transposed: bool = eqx.field(static=True)


class BlockDiagonal3Solver(lx.AbstractLinearSolver):
    """Least-squares solves with a block-diagonal operator ``(batch, 3) -> (batch, ...)``.

    ``compute`` returns, block by block, ``(A^T A)^-1 A^T b`` (the Gauss-Newton
    step for a Jacobian, the ordinary solution for a square block); the
    transposed operator gets the minimum-norm solution ``A (A^T A)^-1 c``.
    The operator must take a single array of shape ``(batch, 3)`` and return
    a single array whose leading dimension is ``batch``.
    """

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]) -> _BlockState:
        del options
        in_struct = operator.in_structure()
        out_struct = operator.out_structure()
        if not isinstance(in_struct, jax.ShapeDtypeStruct) or in_struct.ndim != 2 or in_struct.shape[1] != 3:
            raise ValueError(
                f"BlockDiagonal3Solver needs an operator on one (batch, 3) array, got {in_struct}"
            )
        if not isinstance(out_struct, jax.ShapeDtypeStruct) or out_struct.shape[:1] != in_struct.shape[:1]:
            raise ValueError(
                f"BlockDiagonal3Solver needs an output with leading dimension {in_struct.shape[0]}, "
                f"got {out_struct}"
            )
        batch = in_struct.shape[0]
        blocks = block_columns(operator.mv, batch, in_struct.dtype)
        return _BlockState(
            blocks, damped_normal_matrix(blocks), in_struct.shape, out_struct.shape, False
        )

    def compute(self, state: _BlockState, vector, options: dict[str, Any]):
        del options
        batch = state.blocks.shape[0]
        if not state.transposed:
            rhs = jnp.einsum("bmi,bm->bi", state.blocks, vector.reshape(batch, -1))
            solution = solve_spd3(state.normal, rhs).reshape(state.in_shape)
        else:
            y = solve_spd3(state.normal, vector.reshape(batch, 3))
            solution = jnp.einsum("bmi,bi->bm", state.blocks, y).reshape(state.out_shape)
        return solution, lx.RESULTS.successful, {}

    def transpose(self, state: _BlockState, options: dict[str, Any]):
        flipped = _BlockState(
            state.blocks, state.normal, state.out_shape, state.in_shape, not state.transposed
        )
        return flipped, options

    def conj(self, state: _BlockState, options: dict[str, Any]):
        return state, options  # real arithmetic only

    def assume_full_rank(self) -> bool:
        # Each block is full column rank or, for an empty pair, zero; the
        # damping makes both behave as full rank, so the cheaper derivative
        # rule of lineax applies.
        return True
