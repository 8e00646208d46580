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
from collections.abc import Callable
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

# basis status of a column or row (HighspyLP.solve's ``basis``): basic, nonbasic at its lower / upper bound
BASIC, LOWER, UPPER = 0, 1, 2
_STATUS = (
    (highspy.HighsBasisStatus.kBasic, highspy.HighsBasisStatus.kLower, highspy.HighsBasisStatus.kUpper)
    if highspy is not None
    else ()
)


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

    Where the simplex starts:

    - with ``warm_start``, from the previous call's optimal basis when the row bounds moved little
      since (at most ``warm_max_change`` on the rows ``scene_rows``, those that carry the scene; always
      without a crash basis to compare with): the matrix and the cost are unchanged, so that basis stays
      *dual* feasible after the bound change and the dual simplex (``options``) restarts from it (the
      standard warm start for MPC re-solves, here the same lane 0.1 s later);
    - else, when the call offers a ``crash`` basis (a callable returning ``(col_status, row_status)`` in
      :data:`BASIC`, :data:`LOWER`, :data:`UPPER`), from that basis with ``crash_options`` (the primal
      simplex: a crash basis at a feasible plan is primal feasible): scenes unrelated to the previous
      call's (a new episode, a lane that just appeared, a restart) start there;
    - else cold, from HiGHS's slack basis.

    After a failed solve (infeasible lane, error) the basis is dropped. Every path ends at the simplex's
    optimum of the same LP (or its proof of infeasibility).
    """

    def __init__(
        self,
        A: sp.csc_matrix,
        c: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        options: dict,
        warm_start: bool,
        crash_options: dict | None = None,
        warm_max_change: float = math.inf,
        scene_rows: slice = slice(0, 0),
    ) -> None:
        assert highspy is not None
        self.h = _QuietHighs()
        self.h.setOptionValue("output_flag", False)
        self.options = dict(options)
        self.crash_options = {**self.options, **(crash_options or {})}
        for key, value in self.crash_options.items():  # checked once, both sets
            if self.h.setOptionValue(key, value) != highspy.HighsStatus.kOk:
                raise ValueError(f"decision: bad highspy option {key}={value!r}")
        self._set(self.options)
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
        self.warm_max_change = warm_max_change
        self.scene_rows = scene_rows
        self._has_basis = False
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self.n_crash = 0  # solves started from a crash basis

    def _set(self, options: dict) -> None:
        for key, value in options.items():
            self.h.setOptionValue(key, value)

    def _change(self, lba: np.ndarray, uba: np.ndarray) -> float:
        """The largest change of the scene rows' finite bounds since the last call."""
        if self._last is None:
            return math.inf
        r = self.scene_rows
        change = 0.0
        for new, old in ((lba[r], self._last[0][r]), (uba[r], self._last[1][r])):
            finite = np.isfinite(new) & np.isfinite(old)
            if np.any(np.isfinite(new) != np.isfinite(old)):
                return math.inf
            if finite.any():
                change = max(change, float(np.max(np.abs(new[finite] - old[finite]))))
        return change

    def solve(
        self,
        lba: np.ndarray,
        uba: np.ndarray,
        crash: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> LPResult:
        h = self.h
        h.changeRowsBounds(len(self.rows), self.rows, lba, uba)
        warm = self.warm_start and self._has_basis
        if warm and crash is not None:
            warm = self._change(lba, uba) <= self.warm_max_change
        self._last = (np.array(lba, dtype=float), np.array(uba, dtype=float))
        if warm:
            return self._result(h.run())
        h.clearSolver()
        if crash is not None:
            col_status, row_status = crash()
            basis = highspy.HighsBasis()
            basis.col_status = [_STATUS[c] for c in col_status]
            basis.row_status = [_STATUS[r] for r in row_status]
            basis.valid = True
            if h.setBasis(basis) == highspy.HighsStatus.kOk:  # else (not a basis): cold
                self.n_crash += 1
                self._set(self.crash_options)
                run_status = h.run()
                self._set(self.options)
                return self._result(run_status)
            h.clearSolver()
        return self._result(h.run())

    def _result(self, run_status) -> LPResult:
        h = self.h
        iterations = int(h.getInfo().simplex_iteration_count)
        status = h.getModelStatus()
        ok = run_status != highspy.HighsStatus.kError and status == highspy.HighsModelStatus.kOptimal
        self._has_basis = ok
        if not ok:
            h.clearSolver()
            return LPResult(False, h.modelStatusToString(status), None, math.inf, iterations)
        z = np.asarray(h.getSolution().col_value)
        return LPResult(
            True, h.modelStatusToString(status), z, float(h.getInfo().objective_function_value), iterations
        )
