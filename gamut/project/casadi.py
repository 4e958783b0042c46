"""IPOPT through CasADi: one projection problem at a time.

The objective, its gradient and its exact Hessian are evaluated behind CasADi callbacks
(buffer interface) by :class:`~gamut.project.objective.InkImages`: compiled per-sample kernels
and BLAS. The Hessian of ``D`` in the weights is ``A^T blockdiag(H_s) A`` with ``A`` the dense
(3S, N) ink-image matrix, a single matrix product, where an SX expression of it costs over a
million instructions per evaluation. IPOPT minimises ``log(D / D(x0))``, invariant to the
scale of ``D`` (which spans decades), starting next to the nearest single composite.

A :class:`CasadiProjector` is **not** thread-safe: the CasADi function, its callbacks'
memo of the last iterate and its work buffers belong to one thread.
:class:`gamut.project.Projector` keeps one per thread.

References
----------
.. [WB06] A. Waechter, L. T. Biegler, "On the implementation of an interior-point filter
   line-search algorithm for large-scale nonlinear programming", Math. Prog. 106, 2006 (IPOPT).
.. [AGHRD19] J. A. E. Andersson, J. Gillis, G. Horn, J. B. Rawlings, M. Diehl, "CasADi: a
   software framework for nonlinear optimization and optimal control", Math. Prog. Comp. 11,
   2019.
"""

from __future__ import annotations

from typing import Any, Callable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..cli import interrupt_after
from .objective import InkImages

__all__ = ["CasadiProjector"]

# Floor of D inside log(D): far below any distance that matters (d = D^(1/p) ~ 1e-75).
_TINY = 1e-300


class _Callback(ca.Callback):
    """A CasADi callback evaluating ``fn(x, target, scale, *rest)`` in numpy."""

    def __init__(self, name: str, sp_in: list, sp_out: list, fn: Callable, jacobian: Callable | None = None):
        ca.Callback.__init__(self)
        self._sp_in, self._sp_out, self._fn, self._jac_factory = sp_in, sp_out, fn, jacobian
        self._jacs: list = []
        self.construct(name, {})

    def get_n_in(self):
        return len(self._sp_in)

    def get_n_out(self):
        return len(self._sp_out)

    def get_sparsity_in(self, i):
        return self._sp_in[i]

    def get_sparsity_out(self, i):
        return self._sp_out[i]

    def eval(self, arg):
        outs = self._fn(*[np.asarray(a.full()).ravel(order="F") for a in arg])
        return [ca.DM(sp, np.ravel(v, order="F")) for sp, v in zip(self._sp_out, outs)]

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        # Buffers instead of DM conversions: the per-call overhead drops from ~0.1 ms to a few
        # microseconds. Arguments and results are the nonzeros, column-major.
        outs = self._fn(*[np.frombuffer(a, dtype=np.float64) for a in arg])
        for buf, v in zip(res, outs):
            if buf is not None:  # None: the caller does not want this output
                np.frombuffer(buf, dtype=np.float64)[:] = np.ravel(v, order="F")
        return 0

    def has_jacobian(self):
        return self._jac_factory is not None

    def get_jacobian(self, name, inames, onames, opts):
        # CasADi asks for one per derivative function it builds; each must stay alive as long
        # as this callback (CasADi holds no Python reference).
        jac = self._jac_factory()
        self._jacs.append(jac)
        return jac


class CasadiProjector:
    """IPOPT (through CasADi) for one problem at a time, built once per (ink set, metric).

    Not thread-safe (see the module docstring): one per thread.

    Parameters
    ----------
    images : InkImages
        The composites' images under the metric (shared, immutable).
    tol : float
        IPOPT's convergence tolerance on the scaled problem.
    max_iter : int
    """

    def __init__(self, images: InkImages, tol: float = 1e-10, max_iter: int = 200, objective: str = "log-newton",
                 ipopt_options: dict | None = None) -> None:
        self.images = images
        self._work = images.workspace()
        n, s = self.images.n_composites, self.images.n_samples
        self._n, self._s = n, s
        dense = ca.Sparsity.dense
        sp_x, sp_p = dense(n, 1), dense(3 * s + 1, 1)
        img = self.images
        work = self._work

        def unpack(p):
            p = p.ravel()
            return p[:-1].reshape(3, s).T, p[-1]

        # The objective IPOPT sees. "log": log(D / D(x0)), invariant to the scale of D, whose
        # optimum ranges over many decades (in-gamut targets reach D ~ 0), so IPOPT's absolute
        # tolerances act as relative ones; derivatives grad = g / D, H / D - g g^T / D^2.
        # "log-newton" (default): the same objective with H / D as its Hessian (20 instead of
        # 22 median iterations, 32 instead of 44 at most, on MERL). "scaled": D / D(x0),
        # which stops up to ~1 % above the optimum at IPOPT's tolerances.
        log = objective in ("log", "log-newton")
        # "log-newton": the Hessian of D / D(x) at x (no -g g^T / D^2 term, which is nearly
        # null on the face at the optimum): no inertia corrections from that term.
        psd_log = objective == "log-newton"
        if objective not in ("log", "log-newton", "scaled"):
            raise ValueError(f"objective: expected 'log' or 'scaled', got {objective!r}")
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))  # CasADi stores column-major
        tri_r, tri_c = rows[order], cols[order]

        def value(D, sc):
            return np.log(max(D, _TINY) / sc) if log else D / sc

        # IPOPT asks for the gradient and then the Hessian at the same accepted iterate: the
        # gradient request evaluates both, the Hessian request reuses them.
        last: dict[str, Any] = {"key": None}

        def second_order(x, p):
            key = x.tobytes() + p.tobytes()
            if last["key"] != key:
                t, _ = unpack(p)
                last["value"] = img.evaluate(x.ravel(), t, 2, work)
                last["key"] = key
            return last["value"]

        def f(x, p):
            t, sc = unpack(p)
            return [value(img.evaluate(x.ravel(), t, 0, work), sc)]

        def grad(x, p):
            _, sc = unpack(p)
            D, g, _ = second_order(x, p)
            return D, (g / max(D, _TINY) if log else g / sc), sc

        def jac_f(x, p, _out):
            # d/dp is not needed (parameter multipliers are not computed) but must be shaped.
            return [grad(x, p)[1][None, :], np.zeros((1, 3 * s + 1))]

        def grad_f(x, p):
            D, g, sc = grad(x, p)
            return [value(D, sc), g]

        def hess(x, p, lam_f, _lam_g):
            _, sc = unpack(p)
            D, g, h = second_order(x, p)
            if log:
                D = max(D, _TINY)
                h = h / D if psd_log else h / D - np.outer(g / D, g / D)
            else:
                h = h / sc
            h *= float(lam_f[0])
            return [h[tri_r, tri_c]]  # the nonzeros of the upper triangle, column-major

        self._jcb = lambda: _Callback("proj_jac_f", [sp_x, sp_p, dense(1, 1)], [dense(1, n), dense(1, 3 * s + 1)], jac_f)
        self._fcb = _Callback("proj_f", [sp_x, sp_p], [dense(1, 1)], f, jacobian=self._jcb)
        self._gcb = _Callback("proj_grad_f", [sp_x, sp_p], [dense(1, 1), sp_x], grad_f)
        self._hcb = _Callback("proj_hess_l", [sp_x, sp_p, dense(1, 1), dense(1, 1)], [ca.Sparsity.upper(n)], hess)
        x = ca.MX.sym("x", n)
        p = ca.MX.sym("p", 3 * s + 1)
        nlp = {"x": x, "p": p, "f": self._fcb(x, p), "g": ca.sum1(x)}
        opts = {
            "grad_f": self._gcb,
            "hess_lag": self._hcb,
            "calc_lam_p": False,
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": tol,
            "ipopt.max_iter": max_iter,
            # Adaptive barrier updates: ~15 iterations instead of ~22 with the monotone rule.
            "ipopt.mu_strategy": "adaptive",
        }
        opts.update({f"ipopt.{k}": v for k, v in (ipopt_options or {}).items()})
        with interrupt_after():  # CasADi would turn a Ctrl-C here into a RuntimeError
            self.solver = ca.nlpsol("project", "ipopt", nlp, opts)

    def solve_one(self, target: NDArray[np.float64], x0: NDArray[np.float64] | None = None):
        """Weights, D, iterations, status for one perceptual target (S, 3)."""
        n = self._n
        x0 = np.full(n, 1.0 / n) if x0 is None else np.asarray(x0, dtype=np.float64)
        scale = max(self.images.evaluate(x0, target, 0, self._work), 1e-300)
        p = np.concatenate([target.T.ravel(), [scale]])
        try:
            with interrupt_after():  # CasADi would swallow a Ctrl-C inside IPOPT
                sol = self.solver(x0=x0, p=p, lbx=0.0, ubx=1.0, lbg=1.0, ubg=1.0)
        except RuntimeError:
            return x0, self.images.evaluate(x0, target, 0, self._work), 0, 3
        stats = self.solver.stats()
        x = np.clip(np.asarray(sol["x"]).ravel(), 0.0, None)
        x /= x.sum()
        ok = stats.get("success", False) or stats.get("return_status") == "Solved_To_Acceptable_Level"
        status = 0 if ok else (1 if stats.get("return_status") == "Maximum_Iterations_Exceeded" else 3)
        return x, self.images.evaluate(x, target, 0, self._work), int(stats.get("iter_count", 0)), status
