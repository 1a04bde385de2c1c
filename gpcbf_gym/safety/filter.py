"""GP-HOCBF safety filter: the minimal change of a nominal torque that keeps the tool safe.

At a state ``x`` with nominal torque ``u_nom`` the filter solves (paper eq. 41 with the sound,
element-wise input-gain bound of NOTES section 3)

    min_u   (u - u_nom)^T W (u - u_nom)
    s.t.    c_i + g_i^T u - rho_i^T |u - u_c| >= 0   for every barrier row i (``hocbf.py``):
                                                   each (point, obstacle of any shape) pair,
                                                   [joint limits, workspace, self-collision]
                                                   [and every joint, with joint_speed_limits]
            -u_max <= u <= u_max

with ``W = I`` (``cost="plain"``, the paper's) or ``W = Mh^-1 / ||Mh^-1||`` (``"inverse_inertia"``,
the default: a torque change is measured by the acceleration it causes, so corrections are made
by the joints that move the tool, not mostly by the light wrists). The problem is convex. It is
formulated in cvxpy with Parameters (DPP), ``|u|`` as ``cp.abs``: the reference
(``qp_solver="cvxpy"``); the default solves the same QP in epigraph form with DAQP
(``qp_solver="daqp"``, see ``qp.py``), about 10 times faster (``make bench``) and equal to
1e-6 (tested).

One call (:meth:`GPHOCBFFilter.filter`) is one path of named steps, each reported in
:class:`SafetyReport` (``solver_status``, ``screened``, ``budget_cut``); the full algorithm,
with the reasons for each step, is on the docs' Concepts page (``docs/concepts.md``, "The
filter, step by step", whose numbers the methods below cite):

0. **screen** (``FilterConfig.screen``; :meth:`GPHOCBFFilter._screen`): ``u_nom`` checked
   against sound, looser rows that need no ``N^2`` product; if it passes, it is returned.
1. **rows** (:meth:`GPHOCBFFilter.rows`): the HOCBF rows with the GP bounds at ``x``; ``u_nom``
   in the box and meeting them is returned as is (``"inactive"``).
2. **hard QP** (``_solve``; with the bound centred at the nominal torque ``_solve_centred``,
   the concepts page's step 6: on the exact cone's inner approximations in turn, then refined
   on the tangent at the answer): on the configured backend, in its scaled form, polished
   (``kkt.py``), accepted only if it meets every row (``"optimal:<backend>"``).
3. **certificate** (``certificate.py``): if the rows are not proven infeasible, the other
   backend, then the safe point towards the certificate's (``"feasible_point"``).
4. **relaxed QP** or **max margin** on rows proven infeasible (``"relaxed:<backend>"``,
   ``"max_margin"``); then the certificate's point if the solvers fail (``"fallback"``).

The filter computes from the nominal model, the obstacles, an uncertainty source and the state:
never from a simulator.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpcbf_gym.constraints import ArmConstraints
from gpcbf_gym.robot._validate import as_vector, positive
from gpcbf_gym.robot.points import ControlPoint
from gpcbf_gym.safety.bounds import ScreenTerms, UncertaintySource
from gpcbf_gym.safety.certificate import FeasibilityCertificate, certify
from gpcbf_gym.safety.config import ROW_TOLERANCE, SLACK_WEIGHT, FilterConfig
from gpcbf_gym.safety.diagnosis import diagnose
from gpcbf_gym.safety.hocbf import HOCBFRows, ModelRows, bounded_rows, model_rows
from gpcbf_gym.safety.kkt import polish
from gpcbf_gym.safety.qp import QP_BACKENDS, QPBackend, RobustQP, ScaledQP, scale
from gpcbf_gym.shapes import SHAPE_TYPES, Obstacle, shape_name
from gpcbf_gym.types import ControlModel

TIMING_PARTS = ("model_s", "screen_s", "uncertainty_s", "assembly_s", "qp_s")
"""The parts of a filter call :attr:`SafetyReport.timings` measures (with ``other_s``)."""


@dataclass(frozen=True)
class SafetyReport:
    """What one filter call did (all torques in Nm, barrier values in the units of ``b``).

    Attributes:
        mode: the uncertainty source's mode (``nominal``, ``gp``, ``oracle``).
        u_nominal, u_safe: (n,) torques, Nm.
        intervened: whether ``u_safe`` differs from ``u_nominal``.
        b: (k,) barrier values of the ``k`` barrier rows (obstacle pairs, then the arm's
            constraints; :meth:`GPHOCBFFilter.row_names` names them), each in its row's units
            (m^2 for spheres, boxes, capsules and self-collision pairs, m for planes and the
            workspace, rad for joint limits). psi1: (k,) ``bd + k1 b``, per second.
        margin: (r,) row values at ``u_safe`` (>= 0 when the row holds; with the exact cone
            bound for a source that has one, which every inner approximation is below): the
            ``k`` obstacle rows, m^2/s^2, then the 12 joint-speed rows if configured (upper then
            lower), rad/s.
        slack: (r,) slack used by the relaxed QP (zeros otherwise).
        feasible: whether ``u_safe`` satisfies every row.
        solver_status: ``inactive``, ``optimal``, ``feasible_point``, ``relaxed`` or
            ``fallback``, with the backend (and a failed solver's own status) after colons.
        solve_time_s: wall time of the call, s.
        timings: its parts, s, adding up to ``solve_time_s``: ``model_s`` (kinematics and
            nominal dynamics), ``screen_s`` (step 0's levels), ``uncertainty_s`` (the
            posterior and the error bounds of every row form built), ``assembly_s`` (the rows'
            arithmetic), ``qp_s`` (solves, polish, certificate and checks, without the row
            forms built meanwhile), ``other_s`` (input checks, the final margins).
        sig_a: (n,) drift GP std at ``x`` (gp mode), else None.
        sig_d: (n, n) total GP std at the query points (interval GP), else None.
        sig_dm: (n, n) posterior std of ``Dm`` (affine GP), rad/s^2 per Nm, else None.
        certificate: when the first hard QP was not accepted, the feasibility certificate
            (:meth:`FeasibilityCertificate.as_dict`: ``lower``/``upper`` bounds on the best
            worst scaled row in the box, ``infeasible``, ``method``, ``point``, ``weights``);
            else None (``feasible=True`` is then certified by ``u_safe`` itself).
        infeasibility: why the rows were proven infeasible (``diagnosis.py``), else None.
        error_lower: (r,) the lower bound the filter used on each row's model-error term
            ``A_i Delta(x, u_safe)`` (the exact cone for a source that has one), in the row's
            units: a bound that holds is what makes the row sound (``gpcbf-eval``'s coverage).
        online_samples: samples the source is conditioned on beyond its training data
            (:meth:`GPHOCBFFilter.observe`), None if it does not learn online.
        screened: whether the screen let ``u_nom`` through (step 0: the screen):
            the rows reported are then the screen's, not the exact posterior's.
        screen_level: the screening level that let it through (0: the GP prior's covariance,
            1: given a subset of the data, 2: level 1's at a nearby state widened by the
            kernel distance), None for a step the screen did not pass.
        screen_bounded_mean: whether that level bounded the posterior mean from a recent
            state's instead of computing it (no kernel values at the training points), None
            for a step the screen did not pass.
        budget_cut: what the call skipped because it had spent ``FilterConfig.time_budget_s``
            (``"refinement"``: the QP on the tangent at the first answer; ``"forms"``: the
            inner approximations after one that accepted no answer), None if nothing.
    """

    mode: str
    u_nominal: NDArray[np.float64]
    u_safe: NDArray[np.float64]
    intervened: bool
    b: NDArray[np.float64]
    psi1: NDArray[np.float64]
    margin: NDArray[np.float64]
    slack: NDArray[np.float64]
    feasible: bool
    solver_status: str
    solve_time_s: float
    timings: dict[str, float]
    sig_a: NDArray[np.float64] | None = None
    sig_d: NDArray[np.float64] | None = None
    sig_dm: NDArray[np.float64] | None = None
    certificate: dict[str, Any] | None = None
    infeasibility: dict[str, Any] | None = None
    error_lower: NDArray[np.float64] | None = None
    online_samples: int | None = None
    screened: bool = False
    screen_level: int | None = None
    screen_bounded_mean: bool | None = None
    budget_cut: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (for ``info["safety"]``); ``None`` entries are left out."""
        # Arrays copied, dicts one level deep (their entries are the call's own): asdict's
        # recursive deep copy was 0.16 ms of each filter step.
        out: dict[str, Any] = {}
        for name in _REPORT_FIELDS:  # dataclasses.fields at every call: 8 us more
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                out[name] = value.copy()
            elif isinstance(value, dict):
                out[name] = dict(value)
            elif value is not None:
                out[name] = value
        return out


_REPORT_FIELDS = tuple(f.name for f in fields(SafetyReport))


class GPHOCBFFilter:
    """The safety filter core (no Gymnasium, no simulator).

    Args:
        model: the nominal model (dynamics and exact kinematics), e.g. a
            :class:`~gpcbf_gym.robot.NominalModel`.
        obstacles: obstacles of any shape the tool must stay out of (one row each;
            :mod:`gpcbf_gym.shapes`).
        uncertainty: bounds on the model error (nominal, GP or oracle source).
        config: gains and options.
        control_dt: control period, s (each torque is held that long); needed only with
            ``config.joint_speed_limits``.
        points: control points on the arm (:mod:`gpcbf_gym.robot.points`), each kept out of
            every obstacle: one row per (point, obstacle) pair, point-major; None: the tool
            point alone (the model's ``tool_kinematics``).
        constraints: joint limits, a workspace and self-collision pairs
            (:class:`~gpcbf_gym.constraints.ArmConstraints`), rows after the obstacles'; None:
            none.
    """

    def __init__(
        self,
        model: ControlModel,
        obstacles: Sequence[Obstacle],
        uncertainty: UncertaintySource,
        config: FilterConfig | None = None,
        control_dt: float | None = None,
        points: Sequence[ControlPoint] | None = None,
        constraints: ArmConstraints | None = None,
    ) -> None:
        self.model = model
        self.points = points
        self.constraints = constraints
        self.config = config if config is not None else FilterConfig()
        window = self.config.online_window
        conditioned = getattr(uncertainty, "conditioned", None)
        self.uncertainty: UncertaintySource = (
            conditioned(window)
            if conditioned is not None and (window > 0 or getattr(uncertainty, "stateful", False))
            else uncertainty
        )
        self._observed = 0
        self._after_qp = False  # the last call's QP changed the torque
        self.limits = _torque_limits(self.config, model)
        """(n,) the torque box, Nm (``config.torque_limits``, else the model's arm's)."""
        self.n_joints = len(self.limits)
        weight = SLACK_WEIGHT
        self.qp: QPBackend = QP_BACKENDS[self.config.qp_solver](weight)
        other = next(name for name in QP_BACKENDS if name != self.config.qp_solver)
        self.backup_qp: QPBackend = QP_BACKENDS[other](weight)
        self.obstacles = tuple(obstacles)
        speeds = self.config.joint_speed_limits
        self._speed_limits = None if speeds is None else np.asarray(speeds)
        if speeds is not None and len(speeds) != self.n_joints:
            raise ValueError(
                f"FilterConfig.joint_speed_limits has {len(speeds)} numbers for {self.n_joints} "
                "joints"
            )
        if speeds is not None and control_dt is None:
            raise ValueError("joint_speed_limits need the control period: pass control_dt")
        self.control_dt = 0.0 if control_dt is None else positive("control_dt", control_dt)
        self._model_rows: tuple[bytes, ModelRows] | None = None
        self._spent = dict.fromkeys(TIMING_PARTS, 0.0)  # this call's parts so far, s
        budget = self.config.time_budget_s
        self.time_budget_s = np.inf if budget is None else budget
        """s: past it a call takes the shorter sound path (``FilterConfig.time_budget_s``)."""

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The obstacles guarded against; may be replaced between calls (e.g. at a reset)."""
        return self._obstacles

    @obstacles.setter
    def obstacles(self, shapes: Sequence[Obstacle]) -> None:
        shapes = tuple(shapes)
        kinds = tuple(SHAPE_TYPES.values())
        if not shapes or not all(isinstance(s, kinds) for s in shapes):
            raise ValueError(
                f"obstacles must be a non-empty sequence of Sphere, Plane, Box or Capsule, got "
                f"{shapes}"
            )
        self._obstacles = shapes
        self._model_rows = None

    @property
    def constraints(self) -> ArmConstraints | None:
        """The arm's joint-limit, workspace and self-collision rows (None: none); may be
        replaced between calls."""
        return self._constraints

    @constraints.setter
    def constraints(self, constraints: ArmConstraints | None) -> None:
        if constraints is not None and not isinstance(constraints, ArmConstraints):
            raise ValueError(f"constraints must be an ArmConstraints or None, got {constraints!r}")
        self._constraints = constraints
        self._model_rows = None

    def row_names(self) -> tuple[str, ...]:
        """Each row's name, in row order: ``<point>:<shape><index>`` per obstacle pair (``tool:
        sphere0``, ``elbow:box2``), then the constraints' (:meth:`ArmConstraints.names`), then
        ``speed:q<j>:upper`` / ``lower``."""
        points = ("tool",) if self._points is None else tuple(p.name for p in self._points)
        names = [
            f"{point}:{shape_name(shape)}{j}"
            for point in points
            for j, shape in enumerate(self._obstacles)
        ]
        if self._constraints is not None:
            names += self._constraints.names()
        if self._speed_limits is not None:
            names += [f"speed:q{j}:upper" for j in range(self.n_joints)]
            names += [f"speed:q{j}:lower" for j in range(self.n_joints)]
        return tuple(names)

    @property
    def points(self) -> tuple[ControlPoint, ...] | None:
        """The control points guarded (None: the tool point); may be replaced between calls."""
        return self._points

    @points.setter
    def points(self, points: Sequence[ControlPoint] | None) -> None:
        if points is not None:
            points = tuple(points)
            if not points or not all(isinstance(p, ControlPoint) for p in points):
                raise ValueError(
                    f"points must be a non-empty sequence of ControlPoint, got {points}"
                )
        self._points = points
        self._model_rows = None

    @property
    def n_pairs(self) -> int:
        """Obstacle rows: (control points) x (obstacles)."""
        return (1 if self._points is None else len(self._points)) * len(self._obstacles)

    @property
    def learns_online(self) -> bool:
        """Whether :meth:`observe` conditions the uncertainty source (``online_window > 0``
        and a source that can: the affine-kernel GP)."""
        return bool(getattr(self.uncertainty, "learns_online", False))

    def observe(self, x: ArrayLike, u: ArrayLike, qdd: ArrayLike) -> None:
        """Learn from one control period: at state ``x`` (2n,) the torque ``u`` (n,) Nm was
        held and the joints accelerated by ``qdd`` (n,) rad/s^2 (measured: the change of the
        joint speeds over the period divided by it, as encoders give it). Every
        ``online_stride``-th call adds the model error ``qdd - f0_low(x) - g0_low(x) u`` to the
        source's window (``gpcbf_gym/learning/conditioning.py``); a no-op if the filter does not
        learn online. Call :meth:`reset` when the arm jumps (a new episode).

        Raises:
            ValueError: naming the argument, for a misshapen or non-finite one.
        """
        n = self.n_joints
        x = as_vector("x", x, 2 * n)
        u = as_vector("u", u, n)
        qdd = as_vector("qdd", qdd, n)
        if not self.learns_online:
            return
        self._observed += 1
        if (self._observed - 1) % self.config.online_stride:
            return
        cached = self._model_rows
        if cached is not None and cached[0] == x.tobytes():
            f0_low, g0_low = cached[1].f0_low, cached[1].g0_low  # the state just filtered
        else:
            f0_low, g0_low = self.model.acceleration_terms(x)
        self.uncertainty.observe(x, u, qdd - f0_low - g0_low @ u)  # type: ignore[attr-defined]

    def reset(self) -> None:
        """Forget what :meth:`observe` learned (the fitted model stays): at an episode's start."""
        forget = getattr(self.uncertainty, "forget", None)
        if forget is not None:
            forget()
        self._observed = 0
        self._after_qp = False
        self._model_rows = None

    @property
    def mode(self) -> str:
        """``nominal``, ``gp`` or ``oracle``: the uncertainty source's mode."""
        return str(self.uncertainty.mode)

    def rows(
        self,
        x: NDArray[np.float64],
        centre: NDArray[np.float64] | None = None,
        gradient: bool = False,
    ) -> HOCBFRows:
        """The constraint rows at ``x`` (2n,), the input-gain bound centred at ``centre`` (n,)
        Nm (``gradient``: on the exact cone's tangent there) if the uncertainty source can, else
        at zero."""
        can = getattr(self.uncertainty, "centres", False)
        part = self._part(x)
        rows = bounded_rows(
            x, part, self.uncertainty, self.config.k_delta, centre if can else None, gradient
        )
        spent = self._spent
        spent["uncertainty_s"] += rows.timings["uncertainty_s"]
        spent["assembly_s"] += rows.timings["assembly_s"] - part.assembly_s
        return rows

    def _part(self, x: NDArray[np.float64]) -> ModelRows:
        """The model's part of the rows at ``x`` (computed once per state)."""
        c = self.config
        key = x.tobytes()
        if self._model_rows is None or self._model_rows[0] != key:
            part = model_rows(
                x,
                self.model,
                self._obstacles,
                c.k1,
                c.k2,
                self._speed_limits,
                self.control_dt,
                c.speed_decay,
                c.sampled_data,
                self._points,
                self._constraints,
            )
            self._model_rows = (key, part)
            self._spent["model_s"] += part.model_s
            self._spent["assembly_s"] += part.assembly_s
        return self._model_rows[1]

    @property
    def screens(self) -> bool:
        """Whether step 0 (the screen) runs: ``config.screen`` and a source that can."""
        return self.config.screen and bool(getattr(self.uncertainty, "screens", False))

    def _screen(
        self, x: NDArray[np.float64], u_nom: NDArray[np.float64], centred: bool
    ) -> tuple[ModelRows, NDArray[np.float64], ScreenTerms, int] | None:
        """Step 0 (docs/concepts.md): if ``u_nom`` (in the box) meets the rows of one of
        the source's screening levels (loosest first), the model part of the rows, their
        values at ``u_nom`` with the screen's cone bound, that level's bounds and the level;
        else None (its time is ``SafetyReport.timings["screen_s"]``, measured by the caller).
        The rows at ``u_nom`` need no row object: ``c_model + A g0_low u_nom`` plus the
        screen's bound on ``A Delta(x, u_nom)``."""
        part = self._part(x)
        model_part = part.c_model + part.A @ (part.g0_low @ u_nom)
        source: Any = self.uncertainty
        k_delta = self.config.k_delta
        walk = getattr(source, "screen_levels", None)  # a source with screen_terms alone: each
        levels: Iterable[ScreenTerms] = (
            walk(x, part.A, u_nom, k_delta, centred)
            if walk is not None
            else (
                source.screen_terms(x, part.A, u_nom, k_delta, centred, level)
                for level in range(int(getattr(source, "screening_levels", 1)))
            )
        )
        for step, terms in enumerate(levels):
            if all((model_part + terms.lower >= 0.0).tolist()):  # NaN: False
                level = step if terms.level is None else terms.level
                return part, model_part + terms.cone, terms, level
        return None

    def _screened_report(
        self,
        start: float,
        u_nom: NDArray[np.float64],
        screened: tuple[ModelRows, NDArray[np.float64], ScreenTerms, int],
    ) -> tuple[NDArray[np.float64], SafetyReport]:
        """``u_nom`` as the answer, with the report of a step the screen let through."""
        part, margin, terms, level = screened
        u = u_nom.copy()
        end = time.perf_counter()
        report = SafetyReport(
            mode=self.mode,
            u_nominal=u_nom,
            u_safe=u,
            intervened=False,
            b=part.b.copy(),
            psi1=part.psi1.copy(),
            margin=margin,
            slack=np.zeros(len(margin)),
            feasible=all((margin >= -self._tol).tolist()),
            solver_status="inactive",
            solve_time_s=end - start,
            timings=self._timings(start, end),
            sig_a=terms.sig_a,
            sig_dm=terms.sig_dm,
            error_lower=terms.cone,
            online_samples=getattr(self.uncertainty, "online_samples", None),
            screened=True,
            screen_level=level,
            screen_bounded_mean=terms.bounded_mean,
        )
        return u, report

    def filter(self, x: ArrayLike, u_nom: ArrayLike) -> tuple[NDArray[np.float64], SafetyReport]:
        """Safe torque (n,) Nm for state ``x`` (2n,) and nominal torque ``u_nom`` (n,) Nm.

        Raises:
            ValueError: if ``x`` or ``u_nom`` has the wrong shape or is not finite.
        """
        start = time.perf_counter()
        spent = self._spent
        for name in spent:
            spent[name] = 0.0
        x = as_vector("x", x, 2 * self.n_joints)
        u_nom = as_vector("u_nom", u_nom, self.n_joints)
        centred = self.config.bound_centre == "nominal" and bool(
            getattr(self.uncertainty, "centres", False)
        )
        in_box = all((np.abs(u_nom) <= self.limits).tolist())  # a list: faster on 6 numbers
        if in_box and self.screens and (self.config.screen_after_qp or not self._after_qp):
            screen_start, before = time.perf_counter(), spent["model_s"] + spent["assembly_s"]
            screened = self._screen(x, u_nom, centred)
            inside = spent["model_s"] + spent["assembly_s"] - before  # the model part, if made
            spent["screen_s"] = time.perf_counter() - screen_start - inside
            if screened is not None:
                self._after_qp = False
                return self._screened_report(start, u_nom, screened)
        centre = u_nom.clip(-self.limits, self.limits)
        rows = self.rows(x, centre if centred else None)
        solve_start, before = time.perf_counter(), spent["uncertainty_s"] + spent["assembly_s"]
        if in_box and (rows.margin(u_nom) >= 0.0).all():
            outcome = _Outcome(u_nom.copy(), "inactive", np.zeros(len(rows.c)))  # exact at u_nom
        elif centred:
            rows, outcome = self._solve_centred(x, u_nom, centre, rows, start)
        else:
            outcome = self._solve(rows, u_nom)
        u = outcome.u
        intervened = bool(np.max(np.abs(u - u_nom)) > 1e-9)
        self._after_qp = intervened
        rows_inside = spent["uncertainty_s"] + spent["assembly_s"] - before  # forms built there
        spent["qp_s"] = time.perf_counter() - solve_start - rows_inside
        # the exact cone where there is one: every form is below it
        margin, error_lower = rows.cone_terms(u)
        end = time.perf_counter()
        report = SafetyReport(
            mode=self.mode,
            u_nominal=u_nom,
            u_safe=u,
            intervened=intervened,
            b=rows.part.b.copy(),
            psi1=rows.part.psi1.copy(),
            margin=margin,
            slack=outcome.slack,
            feasible=bool((margin >= -self._tol).all()),
            solver_status=outcome.status,
            solve_time_s=end - start,
            timings=self._timings(start, end),
            sig_a=rows.bounds.sig_a,
            sig_d=rows.bounds.sig_d,
            sig_dm=rows.bounds.sig_dm,
            certificate=None if outcome.certificate is None else outcome.certificate.as_dict(),
            infeasibility=outcome.infeasibility,
            error_lower=error_lower,
            online_samples=getattr(self.uncertainty, "online_samples", None),
            screened=False,
            budget_cut=outcome.budget_cut,
        )
        return u, report

    def _timings(self, start: float, end: float) -> dict[str, float]:
        """This call's parts (:data:`TIMING_PARTS`), s, ``other_s`` the rest of ``end -
        start`` (input checks, the choice of path, the final margins): they add up to it."""
        timings = dict(self._spent)
        timings["other_s"] = max(0.0, (end - start) - sum(timings.values()))
        return timings

    def _solve_centred(
        self,
        x: NDArray[np.float64],
        u_nom: NDArray[np.float64],
        centre: NDArray[np.float64],
        centred: HOCBFRows,
        start: float,
    ) -> tuple[HOCBFRows, _Outcome]:
        """Step 6 (docs/concepts.md): the hard QP on the first inner approximation of the
        exact cone that accepts an answer (``centred`` at ``u_c``, the cone's tangent at ``u_c``,
        centred at zero), refined once on the tangent at that answer; if none does, steps 2-5 on
        the rows centred at zero. Past the time budget (the call began at ``start``,
        ``time.perf_counter``) the refinement and the forms after a failed one are skipped."""
        best: tuple[float, HOCBFRows, NDArray[np.float64]] | None = None
        built: list[HOCBFRows] = []
        makers = (
            lambda: centred,
            lambda: self.rows(x, centre, gradient=True),
            lambda: self.rows(x),
        )
        backend = self.qp
        cut: str | None = None
        for backend in (self.qp, self.backup_qp):  # the other backend only if one failed all
            for k, make in enumerate(makers):  # built only when the previous one accepted nothing
                if k == len(built):
                    built.append(make())
                best = self._better(built[k], u_nom, None, backend)
                if best is not None or self._over_budget(start):
                    break
            if best is not None or self._over_budget(start):
                break
        if best is None:
            if self._over_budget(start):
                cut = "forms"
                if len(built) < len(makers):
                    built.append(makers[-1]())  # straight to the rows centred at zero
            rows = built[-1]  # the last form, centred at zero
            outcome = self._solve(rows, u_nom)
            return rows, replace(outcome, budget_cut=cut)
        if self._over_budget(start):
            _, rows, u = best  # sound as it is: it meets the exact cone
            return rows, _Outcome(
                u, f"optimal:{backend.name}", np.zeros(len(rows.c)), None, None, "refinement"
            )
        # once more on the tangent at the answer: exact there, so never worse
        refined = self._better(self.rows(x, best[2], gradient=True), u_nom, best, backend)
        _, rows, u = refined if refined is not None else best
        return rows, _Outcome(u, f"optimal:{backend.name}", np.zeros(len(rows.c)))

    def _over_budget(self, start: float) -> bool:
        """Whether the call that began at ``start`` has spent its time budget."""
        return time.perf_counter() - start > self.time_budget_s

    def _better(
        self,
        rows: HOCBFRows,
        u_nom: NDArray[np.float64],
        best: tuple[float, HOCBFRows, NDArray[np.float64]] | None,
        backend: QPBackend,
    ) -> tuple[float, HOCBFRows, NDArray[np.float64]] | None:
        """``(cost, rows, u)`` of the hard QP on ``rows`` (solved by ``backend``) if accepted,
        meeting the exact cone and cheaper than ``best``; else ``best``."""
        problem = self._problem(rows, u_nom)
        u = self._hard(backend, scale(problem), problem).accepted
        if u is None or not np.all(rows.cone_margin(u) >= -self._tol):
            return best  # the tangent holds only where its value is >= 0: checked here
        cost = float((u - u_nom) @ problem.W @ (u - u_nom))
        return (cost, rows, u) if best is None or cost < best[0] else best

    def _problem(self, rows: HOCBFRows, u_nom: NDArray[np.float64]) -> RobustQP:
        return RobustQP(
            rows.c, rows.G, rows.rho, self._cost_weight(rows), u_nom, self.limits, rows.centre
        )

    def _cost_weight(self, rows: HOCBFRows) -> NDArray[np.float64]:
        """``W`` (n, n): identity, or the symmetrised ``Mh^-1`` normalised to unit norm."""
        if self.config.cost == "plain":
            return np.eye(self.n_joints)
        W = rows.g0_low / np.linalg.norm(rows.g0_low)
        return np.asarray(0.5 * (W + W.T))

    def _solve(self, rows: HOCBFRows, u_nom: NDArray[np.float64]) -> _Outcome:
        """Steps 2-5 (docs/concepts.md): the hard QP, certificate, relaxed QP, fallback."""
        problem = self._problem(rows, u_nom)
        scaled = scale(problem)
        zero = np.zeros(len(rows.c))
        first = self._hard(self.qp, scaled, problem)
        if first.accepted is not None:
            return _Outcome(first.accepted, f"optimal:{self.qp.name}", zero)
        certificate = certify(scaled)
        if not certificate.infeasible:
            second = self._hard(self.backup_qp, scaled, problem)
            if second.accepted is not None:
                return _Outcome(
                    second.accepted, f"optimal:{self.backup_qp.name}", zero, certificate
                )
            if self._meets_rows(problem, certificate.point):
                start = first.candidate if first.candidate is not None else self._clip(u_nom)
                u = _closest_feasible_on_segment(problem, start, certificate.point, self._tol)
                return _Outcome(u, "feasible_point", zero, certificate)
        spread = rows.bounds.drift_spread
        why = (
            diagnose(scaled, certificate, zero if spread is None else spread)
            if certificate.infeasible
            else None  # not proven: the optimum sits within rounding of the rows' boundary
        )
        if self.config.infeasible_action == "max_margin":
            return _Outcome(certificate.point, "max_margin", zero, certificate, why)
        failures = []
        for backend in (self.qp, self.backup_qp):
            result = backend.solve(scaled, relaxed=True)
            if result.u is not None and _finite(result.u) and result.slack is not None:
                slack = np.maximum(result.slack, 0.0)
                status = f"relaxed:{backend.name}"
                return _Outcome(self._clip(result.u), status, slack, certificate, why)
            failures.append(f"{backend.name}:{result.status}")
        status = f"fallback:{':'.join(failures)}"
        return _Outcome(certificate.point, status, zero, certificate, why)

    def _hard(self, backend: QPBackend, scaled: ScaledQP, problem: RobustQP) -> _Attempt:
        """One backend on the hard QP, polished; accepted if in the box and meeting the rows."""
        result = backend.solve(scaled, relaxed=False)
        if result.u is None or not _finite(result.u):
            return _Attempt(None, None)
        exact = polish(scaled, np.clip(result.u / self.limits, -1.0, 1.0))
        u = self._clip(result.u if exact is None else exact * self.limits)
        return _Attempt(u, u if self._meets_rows(problem, u) else None)

    @property
    def _tol(self) -> float:
        return ROW_TOLERANCE

    def _meets_rows(self, problem: RobustQP, u: NDArray[np.float64]) -> bool:
        return bool(np.all(problem.margin(u) >= -self._tol))

    def _clip(self, u: Any) -> NDArray[np.float64]:
        return np.clip(np.asarray(u, dtype=np.float64), -self.limits, self.limits)

    def fallback(self, rows: HOCBFRows) -> NDArray[np.float64]:
        """Torque (n,) Nm that maximises the worst scaled row inside the box (the
        certificate's point); for one row ``c + g^T u - rho^T |u|``, separable in ``u``, it is
        ``u_j = u_max,j sign(g_j)`` where ``|g_j| > rho_j`` and ``u_j = 0`` elsewhere."""
        problem = RobustQP(
            rows.c,
            rows.G,
            rows.rho,
            np.eye(self.n_joints),
            np.zeros(self.n_joints),
            self.limits,
            rows.centre,
        )
        return certify(scale(problem)).point


@dataclass(frozen=True)
class _Attempt:
    candidate: NDArray[np.float64] | None  # the solver's answer, polished and clipped
    accepted: NDArray[np.float64] | None  # the same if it meets every row


@dataclass(frozen=True)
class _Outcome:
    u: NDArray[np.float64]
    status: str
    slack: NDArray[np.float64]
    certificate: FeasibilityCertificate | None = None
    infeasibility: dict[str, Any] | None = None
    budget_cut: str | None = None


def _closest_feasible_on_segment(
    problem: RobustQP, start: NDArray[np.float64], end: NDArray[np.float64], tol: float
) -> NDArray[np.float64]:
    """The point ``start + t (end - start)`` with the smallest ``t`` in [0, 1] that meets every
    row (``end`` does). The rows are concave, so the feasible ``t`` form an interval ending at 1:
    bisection."""
    low, high = 0.0, 1.0
    if np.all(problem.margin(start) >= -tol):
        return start
    for _ in range(60):
        middle = 0.5 * (low + high)
        if np.all(problem.margin(start + middle * (end - start)) >= -tol):
            high = middle
        else:
            low = middle
    return start + high * (end - start)


def _finite(u: Any) -> bool:
    return u is not None and bool(np.all(np.isfinite(u)))


def _torque_limits(config: FilterConfig, model: ControlModel) -> NDArray[np.float64]:
    """(n,) the filter's torque box, Nm: ``config.torque_limits``, else the torque limits of the
    model's arm (``model.robot.spec``, a :class:`~gpcbf_gym.robot.NominalModel`'s).

    Raises:
        ValueError: if neither gives limits, or they do not match the model's joint count.
    """
    robot = getattr(model, "robot", None)
    spec = getattr(robot, "spec", None)
    if config.torque_limits is not None:
        limits = np.asarray(config.torque_limits, dtype=np.float64)
    elif spec is not None:
        limits = spec.torque_limit_array
    else:
        raise ValueError(
            f"FilterConfig.torque_limits is None and the model ({type(model).__name__}) has no "
            "robot spec to take them from: give the torque limits"
        )
    if spec is not None and len(limits) != spec.n_joints:
        raise ValueError(
            f"FilterConfig.torque_limits has {len(limits)} numbers for the {spec.n_joints} "
            f"joints of {spec.name}"
        )
    return limits
