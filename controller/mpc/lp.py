"""Linear-program back-ends of the lane-change decision: one LP, built once, re-solved with new row bounds.

The LP is ``min c^T z  s.t.  lba <= A z <= uba,  lbx <= z <= ubx`` where ``A``, ``c``, ``lbx`` and ``ubx``
are fixed when the back-end is built and each :meth:`solve` sets only the row bounds ``lba``, ``uba``
(the decision's LP of one lane shape, :class:`controller.mpc.decision.LaneLP`). Two back-ends give the
optimum of the same LP:

- :class:`HighspyLP`: HiGHS through its own Python API ``highspy``: one persistent instance whose dual
  simplex restarts from the previous call's optimal basis (warm start);
- :class:`CasadiLP`: any ``casadi.conic`` plugin (``"highs"`` by default), a cold solve every call.

:func:`resolve_lp_solver` picks the casadi.conic fallback when ``highspy`` is not installed. HiGHS's
console output (its banner included) is switched off in both.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

try:  # HiGHS's own Python API: persistent instance, bound updates, warm-started simplex
    import highspy
except ImportError:  # pragma: no cover - optional dependency, casadi.conic is the fallback
    highspy = None

log = logging.getLogger(__name__)

if highspy is not None:

    class _QuietHighs(highspy.Highs):
        """A ``highspy.Highs`` that prints nothing, not even HiGHS's banner.

        ``highspy.Highs()`` writes the banner, the first time in a process, when its constructor installs
        the Python callbacks (``enableCallbacks``), before any option can be set on the instance; so
        ``output_flag`` is switched off just before that.
        """

        def enableCallbacks(self) -> None:
            self.setOptionValue("output_flag", False)
            super().enableCallbacks()


HIGHSPY = "highspy"


def resolve_lp_solver(name: str, fallback: str) -> str:
    """The LP backend to use: ``name``, or ``fallback`` (a casadi.conic plugin) when ``name`` is
    ``"highspy"`` and the ``highspy`` package is not installed."""
    if name == HIGHSPY and highspy is None:
        log.warning("decision: highspy is not installed; falling back to casadi.conic '%s'", fallback)
        return fallback
    return name


@dataclass
class LPResult:
    """One LP solve: ``ok`` = proven optimal, ``z`` the primal solution, ``objective`` = c^T z."""

    ok: bool
    status: str
    z: np.ndarray | None
    objective: float
    iterations: int


class CasadiLP:
    """The LP ``min c^T z, lba <= A z <= uba, lbx <= z <= ubx`` through ``casadi.conic`` (any plugin).

    ``options``: nested plugin options under the plugin's name (e.g. ``{"highs": {...}}``), the other
    keys are casadi.conic options. Every call is a cold solve (the plugins keep no basis).
    """

    def __init__(
        self,
        name: str,
        plugin: str,
        A: sp.csc_matrix,
        c: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        options: dict,
    ) -> None:
        opts: dict = {"error_on_fail": False}
        user = dict(options)
        if plugin == "highs":
            opts["highs"] = {"output_flag": False, **user.pop("highs", {})}
        opts.update(user)
        n = A.shape[1]
        self.A = ca.DM(ca.Sparsity(A.shape[0], n, A.indptr.tolist(), A.indices.tolist()), A.data.tolist())
        self.c, self.lbx, self.ubx = ca.DM(c), ca.DM(lbx), ca.DM(ubx)
        self.solver = ca.conic(name, plugin, {"a": self.A.sparsity(), "h": ca.Sparsity(n, n)}, opts)

    def solve(self, lba: np.ndarray, uba: np.ndarray) -> LPResult:
        sol = self.solver(g=self.c, a=self.A, lba=lba, uba=uba, lbx=self.lbx, ubx=self.ubx)
        stats = self.solver.stats()
        z = np.asarray(sol["x"]).reshape(-1)
        iters = stats.get("simplex_iteration_count", stats.get("iter_count", 0))
        return LPResult(
            bool(stats.get("success", False)),
            str(stats.get("return_status", "unknown")),
            z,
            float(sol["cost"]),
            int(iters or 0),
        )


class HighspyLP:
    """The same LP held in one persistent ``highspy.Highs`` instance; a call changes only the row bounds.

    With ``warm_start`` the instance keeps the previous call's optimal basis: the matrix and the cost are
    unchanged, so that basis stays *dual* feasible after the bound change and the dual simplex restarts
    from it (the standard warm start for MPC re-solves, here the same lane 0.1 s later). After a failed
    solve (infeasible lane, error) the basis is dropped and the next call starts cold.
    """

    def __init__(
        self,
        A: sp.csc_matrix,
        c: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        options: dict,
        warm_start: bool,
    ) -> None:
        assert highspy is not None
        self.h = _QuietHighs()
        self.h.setOptionValue("output_flag", False)
        for key, value in options.items():
            if self.h.setOptionValue(key, value) != highspy.HighsStatus.kOk:
                raise ValueError(f"decision: bad highspy option {key}={value!r}")
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = A.shape[1], A.shape[0]
        lp.col_cost_ = np.asarray(c, dtype=float)
        lp.col_lower_, lp.col_upper_ = np.asarray(lbx, dtype=float), np.asarray(ubx, dtype=float)
        lp.row_lower_ = np.full(A.shape[0], -highspy.kHighsInf)
        lp.row_upper_ = np.full(A.shape[0], highspy.kHighsInf)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = A.indptr.astype(np.int32)
        lp.a_matrix_.index_ = A.indices.astype(np.int32)
        lp.a_matrix_.value_ = A.data.astype(float)
        lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = A.shape[1], A.shape[0]
        if self.h.passModel(lp) != highspy.HighsStatus.kOk:
            raise RuntimeError("decision: highspy rejected the LP")
        self.rows = np.arange(A.shape[0], dtype=np.int32)
        self.warm_start = warm_start

    def solve(self, lba: np.ndarray, uba: np.ndarray) -> LPResult:
        h = self.h
        if not self.warm_start:
            h.clearSolver()
        h.changeRowsBounds(len(self.rows), self.rows, lba, uba)
        run_status = h.run()
        status = h.getModelStatus()
        info = h.getInfo()
        ok = run_status != highspy.HighsStatus.kError and status == highspy.HighsModelStatus.kOptimal
        if not ok:
            h.clearSolver()
            return LPResult(
                False, h.modelStatusToString(status), None, math.inf, int(info.simplex_iteration_count)
            )
        z = np.asarray(h.getSolution().col_value)
        return LPResult(
            True,
            h.modelStatusToString(status),
            z,
            float(info.objective_function_value),
            int(info.simplex_iteration_count),
        )
