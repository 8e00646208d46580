"""Real-time iteration (RTI) of an OCP-structured NLP: one Gauss-Newton SQP step per control step.

The standard real-time NMPC scheme (Diehl, Bock, Schloeder 2005, "A real-time iteration scheme for
nonlinear optimization in optimal feedback control"): instead of solving the NLP to convergence at every
step, take one SQP step from the previous solution shifted by one stage, so the solution is tracked
over time while the problem changes. Each step has two phases:

- **preparation** (before the measurement arrives, :meth:`RealTimeIteration.prepare`): linearise the
  constraints at the shifted guess ``w_bar`` (their Jacobian does not depend on the measurement);
- **feedback** (:meth:`RealTimeIteration.feedback`): the measured initial state enters the QP only through
  the bounds of ``dx_0`` (initial-value embedding), the parameters (target lane, leader prediction) through
  the constraint values and the cost gradient; one structure-exploiting QP (``casadi.conic``, HPIPM's
  Riccati-based interior point by default) gives the step ``w = w_bar + dw``.

The QP (``dw``)::

    min  0.5 dw' H dw + grad f(w_bar)' dw
    s.t. lbg - g(w_bar) <= J_g(w_bar) dw <= ubg - g(w_bar),   lbx - w_bar <= dw <= ubx - w_bar

with ``H`` the Hessian of the objective alone (the Gauss-Newton Hessian for a least-squares cost; the
NMPC's cost is quadratic in the variables plus linear slack terms, so it is exact for the cost, positive
semidefinite, and leaves out only the constraints' curvature). The NLP is taken as built (``x``, ``p``,
``f``, ``g``, bounds), so what its builder adds carries over. It must be ordered as HPIPM's OCP QP
interface reads it: ``x = [x_0, u_0, x_1, ..., u_{N-1}, x_N]``, ``g = [dyn_0, path_0, ..., dyn_{N-1},
path_{N-1}]`` with ``dyn_k = x_{k+1} - F(x_k, u_k)`` (the rows are negated here into HPIPM's
``A x_k + B u_k - x_{k+1}``).

After the step, the nonlinear constraint residual of ``w`` (the largest violation of ``lbg <= g(w) <=
ubg``) tells the caller how far the linearisation was off; it decides on a fallback.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controller.mpc.codegen import compiled_functions


@dataclass(frozen=True)
class OCPStructure:
    """Stage sizes of an OCP-ordered NLP: ``N`` stages, ``nx`` states, ``nu`` controls and ``ng`` path
    constraints per stage (after ``nx`` dynamics rows), no path constraints on ``x_N``."""

    N: int
    nx: int
    nu: int
    ng: int

    def dynamics_rows(self) -> np.ndarray:
        """Boolean mask of the dynamics rows in ``g``."""
        per_stage = np.concatenate([np.ones(self.nx, bool), np.zeros(self.ng, bool)])
        return np.tile(per_stage, self.N)

    def x0(self) -> slice:
        """Where ``x_0`` lies in the variable vector."""
        return slice(0, self.nx)


@dataclass
class RTIStep:
    """One feedback phase: ``w`` the new iterate (``w_bar + dw``), ``ok`` the QP solver's success,
    ``residual`` the largest nonlinear constraint violation at ``w``, ``cost`` ``f(w)``, ``lam_g`` the QP's
    multipliers of ``g`` (the SQP multiplier estimate), ``feedback_ms`` the phase's time."""

    w: np.ndarray
    lam_g: np.ndarray
    ok: bool
    status: str
    residual: float
    cost: float
    qp_iterations: int
    feedback_ms: float


class RealTimeIteration:
    """One Gauss-Newton SQP iteration per call on ``nlp`` (see the module docstring).

    ``nlp``: ``{"x", "p", "f", "g"}`` (SX); ``structure``: its stage sizes; ``qp_solver`` a
    ``casadi.conic`` plugin with the OCP interface (``"hpipm"`` or ``"fatrop"``), ``qp_options`` its own
    options; ``codegen`` (``compiler``, ``flags``, ``cache_dir``) compiles the linearisation to C once
    (cached), else it runs on CasADi's virtual machine.
    """

    def __init__(
        self,
        name: str,
        nlp: dict,
        structure: OCPStructure,
        qp_solver: str,
        qp_options: dict,
        codegen: tuple[str, Sequence[str], str] | None = None,
    ) -> None:
        w, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        s = structure
        if w.shape[0] != s.N * (s.nx + s.nu) + s.nx or g.shape[0] != s.N * (s.nx + s.ng):
            raise ValueError(f"rti: the NLP's sizes {w.shape[0]}, {g.shape[0]} do not match {s}")
        self.structure = s
        self._sign = np.where(s.dynamics_rows(), -1.0, 1.0)  # HPIPM's gap rows: A x_k + B u_k - x_{k+1}
        g_qp = ca.diag(ca.DM(self._sign)) @ g
        J = ca.jacobian(g_qp, w)
        H, grad = ca.hessian(f, w)  # the objective's Hessian (Gauss-Newton: no constraint curvature)
        functions = [
            ca.Function(f"{name}_jac", [w, p], [J]),
            ca.Function(f"{name}_val", [w, p], [H, grad, g_qp]),
            ca.Function(f"{name}_check", [w, p], [f, g]),
        ]
        so = compiled_functions(name, functions, *codegen) if codegen is not None else None
        self.compiled = so is not None
        if so is not None:
            functions = [ca.external(fn.name(), so) for fn in functions]
        self._jac, self._val, self._check = functions
        # the parameters the Jacobian depends on (a leader's presence, not its positions): a change of
        # those between preparation and feedback makes the feedback phase linearise again
        self._jac_params = np.array([i for i in range(p.shape[0]) if ca.depends_on(J, p[i])], dtype=int)
        opts = {
            "N": s.N,
            "nx": [s.nx] * (s.N + 1),
            "nu": [s.nu] * s.N + [0],
            "ng": [s.ng] * s.N + [0],
            "error_on_fail": False,
            qp_solver: dict(qp_options),
        }
        if qp_solver == "fatrop":
            opts["structure_detection"] = "manual"
        self.qp = ca.conic(f"{name}_qp", qp_solver, {"h": H.sparsity(), "a": J.sparsity()}, opts)
        self.qp_solver = qp_solver
        self._w_bar: np.ndarray | None = None
        self._p_prep: np.ndarray | None = None
        self._J: ca.DM | None = None
        self.n_relinearised = 0

    @property
    def prepared(self) -> bool:
        return self._w_bar is not None

    def reset(self) -> None:
        self._w_bar = self._p_prep = self._J = None

    def prepare(self, w_bar: np.ndarray, p: np.ndarray) -> None:
        """Preparation phase: linearise the constraints at the shifted guess ``w_bar`` (parameters ``p``:
        those of the last step, the best guess of the next)."""
        self._w_bar = np.asarray(w_bar, dtype=float).copy()
        self._p_prep = np.asarray(p, dtype=float).copy()
        self._J = self._jac(self._w_bar, self._p_prep)

    def feedback(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lbg: np.ndarray,
        ubg: np.ndarray,
    ) -> RTIStep:
        """Feedback phase: the QP at the prepared point with the measured ``x0`` (initial-value
        embedding: ``dx_0 = x0 - x_bar_0``) and the current parameters ``p``; ``lbx``/``ubx`` are the
        variables' bounds (those of ``x_0`` are replaced by ``x0``), ``lbg``/``ubg`` the constraints'."""
        if self._w_bar is None:
            raise RuntimeError("rti: feedback before any preparation")
        t0 = time.perf_counter()
        w_bar, p = self._w_bar, np.asarray(p, dtype=float)
        if self._jac_params.size and np.any(p[self._jac_params] != self._p_prep[self._jac_params]):
            self._J = self._jac(w_bar, p)
            self.n_relinearised += 1
        H, grad, g_bar = self._val(w_bar, p)
        g_bar = np.asarray(g_bar).reshape(-1)
        sign = self._sign
        lba = np.where(sign > 0, lbg, -ubg) - g_bar
        uba = np.where(sign > 0, ubg, -lbg) - g_bar
        lbx_d, ubx_d = lbx - w_bar, ubx - w_bar
        i0 = self.structure.x0()
        lbx_d[i0] = ubx_d[i0] = np.asarray(x0, dtype=float) - w_bar[i0]
        sol = self.qp(h=H, g=grad, a=self._J, lba=lba, uba=uba, lbx=lbx_d, ubx=ubx_d)
        stats = self.qp.stats()
        dw = np.asarray(sol["x"]).reshape(-1)
        w = w_bar + dw
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(w)))
        residual, cost = math.inf, math.nan
        if np.all(np.isfinite(w)):
            f_w, g_w = self._check(w, p)
            g_w = np.asarray(g_w).reshape(-1)
            residual = float(np.max(np.maximum(lbg - g_w, 0.0) + np.maximum(g_w - ubg, 0.0), initial=0.0))
            cost = float(f_w)
        return RTIStep(
            w=w,
            lam_g=sign * np.asarray(sol["lam_a"]).reshape(-1),
            ok=ok,
            status=str(stats.get("return_status", "unknown")),
            residual=residual,
            cost=cost,
            qp_iterations=int(stats.get("iter_count", -1)),
            feedback_ms=(time.perf_counter() - t0) * 1e3,
        )
