"""Prioritised inverse kinematics on a locked task, with the project's damped least-squares solver.

- :func:`reach_task`: Gauss–Newton from the robot's start onto the locked task (a start configuration).
- :func:`track_in_nullspace`: hold the locked task exactly and bring a body point to a sequence of
  targets as closely as its nullspace allows,
  Δq = J1⁺e1 + (J2 N1)⁺ (e2 − J2 J1⁺ e1),  N1 = I − J1⁺J1  (J1: locked task, J2: the point).
- :func:`track_within_limits`: the same tracking, from a start that keeps the robot within its
  limits (a continuum robot's module stretch, an arm's joint limits): the start's branch if it stays
  within them, else poses found by a constrained IK (IPOPT on the symbolic chain) from several starts,
  else the constrained IK at every step (:func:`track_constrained`), which keeps the limits and comes
  as close to each target as they allow, if that is close enough (:data:`MAX_MISS`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from kinematics.target import BodyPoint, TargetRobot, point_name
from kinematics.least_squares import DampedLeastSquares, NoSolutionError
from nullspace.tasks import Task

LOCK_DAMPING = 1e-12  # λ of the locked task's pseudo-inverse: only there to keep JJᵀ invertible


def reach_task(robot: TargetRobot, locked: Task, iterations: int = 100, tolerance: float = 1e-12) -> np.ndarray:
    """A configuration (n_q,) on ``locked``, from the robot's start; raises :class:`NoSolutionError`."""
    solver = DampedLeastSquares(damping=LOCK_DAMPING, iterations=iterations, tolerance=tolerance)
    def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, J = locked.error_and_jacobian(q)
        return -e, J

    q, converged = solver.solve(residual, robot.start())
    if not converged:
        raise NoSolutionError(f"the locked {locked.name} target {locked.target.tolist()} is not reachable from the robot's start")
    return q


def track_in_nullspace(robot: TargetRobot, locked: Task, s: BodyPoint, targets: np.ndarray, q0: np.ndarray,
                       iterations: int = 20, damping: float = 1e-6) -> np.ndarray:
    """q (N, 3n) holding ``locked`` while the point at arc parameter s follows targets (N, 3) m,
    warm-started from q0 (3n,); ``damping`` is λ (m²) of the point task in the nullspace."""
    solver = DampedLeastSquares(damping=LOCK_DAMPING, iterations=iterations, tolerance=0.0, step_tolerance=1e-9)
    def locked_residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e1, J1 = locked.error_and_jacobian(q)
        return -e1, J1

    def point_in_nullspace(target: np.ndarray):
        def motion(q, J1, J1_pinv, first):
            point, J2 = robot.point_and_jacobian(q, s)
            e2 = target - point
            A = J2 @ (np.eye(robot.n_q) - J1_pinv @ J1)
            return A.T @ np.linalg.solve(A @ A.T + damping * np.eye(3), e2 - J2 @ first)
        return motion

    return solver.track(lambda target: locked_residual, targets, q0, point_in_nullspace)


REACHED = 1e-6  # m: a start this close to the first target reaches it
START_ATTEMPTS = 8  # constrained IK starts: the straight pose and bent poses drawn around it (a fixed seed)


def _constrained_start(robot: TargetRobot, locked: Task, s: BodyPoint) -> tuple[ca.Function, tuple[np.ndarray, np.ndarray]]:
    """IPOPT: min ‖p_s(q) − target‖² subject to the locked task (e = 0) and the robot's limits (its
    ``symbolic_limit_usage`` within ``usage_limits``); parameter: the target (3,) m. Returns it and
    the constraints' bounds (lbg, ubg)."""
    q = ca.SX.sym("q", robot.n_q)
    target = ca.SX.sym("target", 3)
    point = robot.symbolic_point_at(q, s)
    error = locked.symbolic_error(q)
    usage = robot.symbolic_limit_usage(q)
    constraints = ca.vertcat(error, usage)
    solver = ca.nlpsol("locked_start", "ipopt", {"x": q, "p": target, "f": ca.sumsqr(point - target) / robot.length_scale**2,
                                                 "g": constraints},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"})
    k, m = error.shape[0], usage.shape[0]
    low, high = robot.usage_limits
    bounds = (np.r_[np.zeros(k), np.full(m, low)], np.r_[np.zeros(k), np.full(m, high)])
    return solver, bounds


STEP_PULL = 1e-8  # weight of ‖Δq‖² (in q_scale units) against the squared miss (in length_scale units)
MAX_MISS = 0.25  # the constrained tracking may miss a target by this share of the targets' spread, no more


def track_constrained(robot: TargetRobot, locked: Task, s: BodyPoint, targets: np.ndarray, start: np.ndarray) -> np.ndarray:
    """q (N, n_q): at each target (N, 3) m in turn, IPOPT from the previous step's q, holding the
    locked task exactly and the robot within its limits (bounds a hair inside them), minimising
    ‖p_s(q) − target‖² plus :data:`STEP_PULL` ‖q − q_prev‖²: where a target lies beyond what the
    task and the limits allow, the point comes as close as they let it. ``start`` (n_q,) is on the task."""
    q, target, previous = ca.SX.sym("q", robot.n_q), ca.SX.sym("target", 3), ca.SX.sym("previous", robot.n_q)
    error, usage = locked.symbolic_error(q), robot.symbolic_limit_usage(q)
    miss = ca.sumsqr(robot.symbolic_point_at(q, s) - target) / robot.length_scale**2
    cost = miss + STEP_PULL * ca.sumsqr(q - previous) / robot.q_scale**2
    solver = ca.nlpsol("locked_tracking", "ipopt", {"x": q, "p": ca.vertcat(target, previous), "f": cost, "g": ca.vertcat(error, usage)},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"})
    low, high = robot.usage_limits
    inside = 1e-6 * (high - low)  # IPOPT may end a hair beyond a bound
    k, m = error.shape[0], usage.shape[0]
    lbg, ubg = np.r_[np.zeros(k), np.full(m, low + inside)], np.r_[np.zeros(k), np.full(m, high - inside)]
    out = np.empty((len(targets), robot.n_q))
    current = np.asarray(start, dtype=float)
    for step, point in enumerate(targets):
        current = np.array(solver(x0=current, p=np.r_[point, current], lbg=lbg, ubg=ubg)["x"]).ravel()
        out[step] = current
    return out


def _starts(robot: TargetRobot, locked: Task, s: BodyPoint, target: np.ndarray):
    """Configurations on the locked task to track from, lazily: the start's (:func:`reach_task`),
    then the constrained IK's for the first ``target`` from the start and from poses drawn around it."""
    try:
        yield reach_task(robot, locked)
    except NoSolutionError:
        pass
    solver, (lbg, ubg) = _constrained_start(robot, locked, s)
    rng = np.random.default_rng(0)
    for attempt in range(START_ATTEMPTS):
        bend = 0.0 if attempt == 0 else 0.5 * robot.q_scale
        solution = solver(x0=robot.start() + bend * rng.normal(size=robot.n_q), p=target, lbg=lbg, ubg=ubg)
        if solver.stats()["success"]:
            yield np.array(solution["x"]).ravel()


def track_within_limits(robot: TargetRobot, locked: Task, s: BodyPoint, targets: np.ndarray) -> np.ndarray:
    """:func:`track_in_nullspace` (N, n_q) of the point at s along targets (N, 3) m, with the robot
    within its limits at every step.

    Tried in order: from the start's configuration on the task (:func:`reach_task`); then
    from the poses that a constrained IK finds for the first target, holding the task and the
    limits, from :data:`START_ATTEMPTS` starts; then :func:`track_constrained` from the first of
    those, kept if no target is missed by more than :data:`MAX_MISS` of the targets' spread. Raises :class:`NoSolutionError` naming the target
    that no start could follow within the limits (or the task, if no pose holds it within them)."""
    def outside(q: np.ndarray) -> np.ndarray:  # (N, 3n) → the steps (indices) where a module leaves the limits
        return np.flatnonzero(~robot.within_limits(np.atleast_2d(q)))

    furthest, closest = -1, np.inf  # the most steps any start followed within the limits; its nearest to the first target
    starts = []
    for start in _starts(robot, locked, s, targets[0]):
        if len(outside(start)) or np.max(np.abs(locked.error(start))) > 1e-8:
            continue
        starts.append(start)
        closest = min(closest, float(np.linalg.norm(robot.point(start, s) - targets[0])))
        q = track_in_nullspace(robot, locked, s, targets, start)
        steps = outside(q)
        if len(steps) == 0:
            return q
        furthest = max(furthest, int(steps[0]))
    missed = ""
    if starts:  # no start's branch stays within the limits: keep them at every step, as close as they allow
        q = track_constrained(robot, locked, s, targets, starts[0])
        misses = np.linalg.norm(np.array([robot.point(step, s) for step in q]) - targets, axis=1)
        spread = float(np.sqrt(np.mean(np.sum((targets - targets.mean(axis=0)) ** 2, axis=1))))
        if not len(outside(q)) and np.max(np.abs(locked.error(q))) <= 1e-8 and misses.max() <= MAX_MISS * spread:
            return q
        missed = (f"; kept within them at every step, it misses target {int(np.argmax(misses))} by {misses.max() * 1e3:.3g} mm, "
                  f"more than {MAX_MISS:g} of the targets' spread ({spread * 1e3:.3g} mm)")
    if furthest < 0:
        raise NoSolutionError(f"no configuration holds the locked {locked.name} target {np.round(locked.target, 4).tolist()} "
                              f"with {robot.limits_description}")
    if furthest == 0 and closest > REACHED:
        where = (f"its first target {np.round(targets[0], 4).tolist()} m is out of reach: the nearest pose within the "
                 f"limits leaves the point {closest * 1e3:.3g} mm from it")
    else:
        where = f"from every start found, it leaves them at step {furthest} (target {np.round(targets[furthest], 4).tolist()} m)"
    raise NoSolutionError(f"with the {locked.name} locked, the point at {point_name(s)} cannot follow its targets with "
                          f"{robot.limits_description}: {where}{missed}")
