"""A small preconditioned conjugate gradient for the resolver's Newton systems (numpy only)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["conjugate_gradient", "conjugate_gradient_reference", "block_jacobi"]


def block_jacobi(A: np.ndarray, block: int) -> np.ndarray:
    """Inverses (n / block, block, block) of the diagonal blocks of A (n, n).

    block must divide n. The resolver uses one block per body (its 75 degrees of freedom):
    the inertia and each body's own contacts live there, and only contacts between the two
    bodies couple them, so CG needs a few iterations instead of ~n."""
    n = A.shape[0]
    if block < 1 or n % block:
        raise ValueError(f"block size {block} does not divide the system size {n}")
    k = n // block
    blocks = np.stack(
        [A[i * block : (i + 1) * block, i * block : (i + 1) * block] for i in range(k)]
    )
    return np.linalg.inv(blocks)


def conjugate_gradient(
    A: np.ndarray,
    b: np.ndarray,
    *,
    tol: float = 1e-8,
    max_iter: int | None = None,
    x0: np.ndarray | None = None,
    block: int = 1,
) -> tuple[np.ndarray, int]:
    """Solve ``A x = b`` for a symmetric positive definite A (n, n); b (n,).

    Block-Jacobi preconditioning with diagonal blocks of size `block` (1 = Jacobi); starts
    from x0 (default 0); stops when ``|r| <= tol |b|`` or after ``max_iter`` iterations
    (default n). Returns ``(x, iterations)``.
    """
    n = b.shape[0]
    max_iter = n if max_iter is None else int(max_iter)
    if block > 1:
        inv = block_jacobi(A, block)
        k = n // block

        def precond(r):
            return (inv @ r.reshape(k, block, 1)).reshape(n)
    else:
        diag = np.diag(A).copy()
        inv_d = np.where(diag > 0, 1.0 / np.where(diag > 0, diag, 1.0), 1.0)

        def precond(r):
            return inv_d * r

    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=b.dtype)
    r = b - A @ x if x0 is not None else b.copy()
    bnorm = _norm(b)
    if bnorm == 0.0:
        return np.zeros_like(b), 0
    if _norm(r) <= tol * bnorm:
        return x, 0
    z = precond(r)
    p = z.copy()
    rz = float(r @ z)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - `it` is returned
        ap = A @ p
        pap = float(p @ ap)
        if pap <= 0.0:  # not positive definite along p: stop with what we have
            break
        alpha = rz / pap
        x += alpha * p
        r -= alpha * ap
        if _norm(r) <= tol * bnorm:
            break
        z = precond(r)
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, it


def _norm(x: np.ndarray) -> float:
    """``float(np.linalg.norm(x))`` of a 1-D float x, bit for bit (it is ``sqrt(x @ x)``),
    without its dispatch: CG calls it every iteration of a 150-unknown system."""
    return math.sqrt(float(x @ x))


def conjugate_gradient_reference(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The slow, obvious twin for tests: a dense solve."""
    return np.linalg.solve(A, b)
