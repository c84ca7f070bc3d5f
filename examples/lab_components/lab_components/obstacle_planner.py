"""An obstacle-avoiding planner on the manifold of Clarke coordinates (issue 21, section 6; the paper's Sec. VII).

The paper names C-space obstacles on the 2-dof manifold as future work. Here the obstacles are
spheres in the robot's base frame (``robot.obstacles``, the ``[[obstacles]]`` of the robot
file), and the forbidden set is never built explicitly: a configuration is tested by the
constant-curvature kinematics of the whole chain (:mod:`common.kinematics`, eqs. (9)-(12)) and
the clearance of :mod:`common.obstacles`. The segments below fix each segment's base, so the
served segments are planned jointly, in the 2S-dimensional space of their Clarke coordinates
:math:`q = (\\bar\\rho_0, \\dots, \\bar\\rho_{S-1})` [m]; segments the planner does not serve stay
where ``request.positions`` puts them.

Free configurations and free legs
---------------------------------
A configuration is free when every obstacle's clearance :math:`c_j(q)` (backbone samples at
``step_m``) is at least ``clearance_m``. The trajectory side moves from waypoint to waypoint at
rest to rest with every segment on the same path primitive (eq. (18)), so a leg is the straight
line :math:`q(\\sigma) = q_a + \\sigma(q_b - q_a)`, :math:`\\sigma \\in [0, 1]`. Along it no backbone
point moves faster than :math:`B = \\sum_i |\\Delta\\bar\\rho_i|/d_i\\,(l_i/2 + \\sum_{j>i} l_j)` [m] per
unit :math:`\\sigma` (:func:`common.obstacles.displacement_bound_m`). A leg is checked on nested
:math:`\\sigma` grids: an interval whose end clearances :math:`c_a, c_b` and backbone motion
:math:`D = B\\,\\Delta\\sigma` satisfy :math:`\\min(c_a, c_b) - D/2 \\ge` ``clearance_m`` is free
throughout (each point stays within :math:`D/2` of its position at one end); any other interval
is halved until :math:`D \\le` ``step_m``. So every check is either at most ``step_m`` of backbone
motion from the next one, or proven free in between by the clearance itself; a leg accepted
has clearance >= ``clearance_m`` at every check, and >= ``clearance_m - step_m/2`` everywhere
between them.

Search
------
If the straight leg from the start (``request.positions``) to the goal (``request.goals``; served
segments without a goal keep their position) is free, the path is the goal alone. Otherwise
RRT-Connect: two trees, from the start and from the goal, grow towards configurations drawn
uniformly in the workspace disk :math:`|\\bar\\rho_i| \\le \\phi_\\max d_i` (eq. (9)) of each served
segment, by steps of at most ``_EXTEND_M`` of backbone motion (the metric is the bound B above),
the other tree greedily connecting to each new node. The path found is shortcut greedily (from
each waypoint, the farthest later one with a free leg), and its smallest clearance, found on the
same nested grids refined around the minimum to ``step_m``, is the path's ``clearance_m``.
The random draws come from ``numpy.random.default_rng(seed)`` afresh for every request, so a
request always gets the same answer.
"""

from __future__ import annotations

import math

import numpy as np

# The project's own pure modules: this package is a plug-in of clarke-framework and runs inside
# it; it does not list the project as a dependency.
from common.obstacles import clearances, displacement_bound_m
from common.planner_components import Path, PlannerContext, PlanRequest, Refusal

#: RRT-Connect's largest extension, in metres of backbone motion (the bound B).
_EXTEND_M = 0.1
#: Backbone motion [m] between the checks of a leg's first grid, before refinement.
_COARSE_M = 0.02


def _number(name: str, value, minimum: float, strict: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not (
            value > minimum if strict else value >= minimum):
        raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {minimum:g}, got {value!r}")
    return float(value)


def _integer(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


class ObstaclePlanner:
    """Collision-free synchronized waypoints around the robot file's spheres (module docstring).

    Parameters
    ----------
    context : common.planner_components.PlannerContext
        ``robot`` (segments, ``framework.phi_max_rad``, ``obstacles``) and the served ``segments``.
    clearance_m : float
        Smallest clearance [m] (>= 0) between the backbone and every obstacle's surface that a
        configuration must keep to be free.
    max_iterations : int
        RRT-Connect iterations (samples) before the planner gives up with ``unreachable`` (>= 1).
    seed : int
        Seed of the random samples (>= 0); the same seed and request give the same path.
    step_m : float
        Backbone sample spacing and the largest backbone motion between two checks of a leg
        near an obstacle [m] (> 0).
    """

    def __init__(self, context: PlannerContext, clearance_m: float = 0.003, max_iterations: int = 2000,
                 seed: int = 0, step_m: float = 0.001):
        self.context = context
        self.clearance_m = _number("clearance_m", clearance_m, 0.0, strict=False)
        self.max_iterations = _integer("max_iterations", max_iterations, 1)
        self.seed = _integer("seed", seed, 0)
        self.step_m = _number("step_m", step_m, 0.0, strict=True)
        robot = context.robot
        self.robot = robot
        self.served = tuple(int(s) for s in context.segments)
        self.obstacles = tuple(robot.obstacles)
        self.radius_m = np.array([robot.framework.phi_max_rad * robot.segments[s].reference_distance_m
                                  for s in self.served])                                   # eq. (9)
        self.evaluations = 0                      # configurations evaluated by the last plan() [-]

    # -------------------------------------------------------------------------------- the request

    def plan(self, request: PlanRequest):
        """A :class:`Path` of free legs from ``request.positions`` to ``request.goals``, or a :class:`Refusal`."""
        self.evaluations = 0
        if not request.goals:
            return Refusal("invalid", "the obstacle planner needs goals (it samples none)")
        S = len(self.robot.segments)
        full = np.zeros((S, 2))
        for s in range(S):
            if s not in request.positions:
                return Refusal("invalid", f"segment {s}: no current position in the request (the obstacle "
                                          f"planner needs every segment's to place the chain)")
            p = self._pair(request.positions[s])
            if p is None:
                return Refusal("invalid", f"segment {s}: position {request.positions[s]!r:.60} is not finite "
                                          f"(re, im) [m]")
            full[s] = p
        goal_full = full.copy()
        for s, g in request.goals.items():
            if s not in self.served:
                return Refusal("invalid", f"segment {s} is not served by this planner (serves {list(self.served)})")
            p = self._pair(g)
            if p is None:
                return Refusal("invalid", f"segment {s}: goal {g!r:.60} is not finite (re, im) [m]")
            phi = math.hypot(p[0], p[1]) / self.robot.segments[s].reference_distance_m
            if phi > self.robot.framework.phi_max_rad * (1 + 1e-9):
                return Refusal("unreachable", f"segment {s}: goal bends {phi:.3f} rad, beyond phi_max = "
                                              f"{self.robot.framework.phi_max_rad:.3f} rad (eq. (9))")
            goal_full[s] = p
        self.base = full
        start, goal = full[list(self.served)], goal_full[list(self.served)]
        for name, q in (("goal", goal), ("start", start)):
            c = self._clearances(q[None])[0]
            if c.size and c.min() < self.clearance_m:
                j = int(np.argmin(c))
                o = self.obstacles[j]
                return Refusal("in_collision", f"{name} configuration: obstacle {j} (centre "
                                               f"{[round(x, 4) for x in o.center_m]} m, radius {o.radius_m:g} m) "
                                               f"has clearance {c[j] * 1e3:.2f} mm, {(self.clearance_m - c[j]) * 1e3:.2f} "
                                               f"mm short of clearance_m = {self.clearance_m * 1e3:.2f} mm")
        if not self.obstacles or self._leg_free(start, goal):
            return Path([dict(request.goals)], self._path_clearance([start, goal]))
        nodes = self._search(start, goal, np.random.default_rng(self.seed))
        if nodes is None:
            return Refusal("unreachable", f"no collision-free path with clearance {self.clearance_m * 1e3:.2f} mm "
                                          f"found in {self.max_iterations} iterations")
        nodes = self._shortcut(nodes)
        waypoints = [{s: (float(q[k, 0]), float(q[k, 1])) for k, s in enumerate(self.served)} for q in nodes[1:]]
        return Path(waypoints, self._path_clearance(nodes))

    @staticmethod
    def _pair(value):
        try:
            re, im = value
            out = np.array([float(re), float(im)])
        except (TypeError, ValueError):
            return None
        return out if np.isfinite(out).all() else None

    # -------------------------------------------------------------------------------- clearance

    def _full(self, q: np.ndarray) -> np.ndarray:
        """Whole-chain configurations (..., S, 2) [m] from served-segment ones (..., S_served, 2)."""
        full = np.broadcast_to(self.base, q.shape[:-2] + self.base.shape).copy()
        full[..., list(self.served), :] = q
        return full

    def _clearances(self, q: np.ndarray) -> np.ndarray:
        """Per-obstacle clearance (K, n_obstacles) [m] of served-segment configurations ``q`` (K, S_served, 2)."""
        self.evaluations += q.shape[0]
        return clearances(self.robot, self._full(q), self.step_m)

    def _leg(self, qa: np.ndarray, qb: np.ndarray, smallest: bool) -> tuple[bool, float]:
        """Check the leg qa -> qb on nested sigma grids (module docstring).

        Returns ``(free, c_min)``: whether every check keeps ``clearance_m``, and the smallest
        clearance seen [m]. ``smallest``: refine until the minimum itself is found to ``step_m``
        of backbone motion, not only until the leg is proven free.
        """
        bound = float(displacement_bound_m(self.robot, self._full(qa), self._full(qb)))
        n = max(1, math.ceil(bound / _COARSE_M))
        sigma = np.linspace(0.0, 1.0, n + 1)
        c = self._clearances(qa[None] + sigma[:, None, None] * (qb - qa)[None]).min(axis=1)
        best = float(c.min())
        if best < self.clearance_m:
            return False, best
        lo, hi, c_lo, c_hi = sigma[:-1], sigma[1:], c[:-1], c[1:]
        while lo.size:
            motion = bound * (hi - lo)
            target = best if smallest else self.clearance_m
            open_ = (np.minimum(c_lo, c_hi) - motion / 2.0 < target) & (motion > self.step_m)
            if not open_.any():
                break
            lo, hi, c_lo, c_hi = lo[open_], hi[open_], c_lo[open_], c_hi[open_]
            mid = 0.5 * (lo + hi)
            c_mid = self._clearances(qa[None] + mid[:, None, None] * (qb - qa)[None]).min(axis=1)
            best = min(best, float(c_mid.min()))
            if best < self.clearance_m:
                return False, best
            lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
            c_lo, c_hi = np.concatenate([c_lo, c_mid]), np.concatenate([c_mid, c_hi])
        return True, best

    def _leg_free(self, qa: np.ndarray, qb: np.ndarray) -> bool:
        return self._leg(qa, qb, smallest=False)[0]

    def _path_clearance(self, nodes) -> float | None:
        """The smallest clearance [m] along the legs between consecutive ``nodes``, None without obstacles."""
        if not self.obstacles:
            return None
        return min(self._leg(a, b, smallest=True)[1] for a, b in zip(nodes, nodes[1:]))

    # -------------------------------------------------------------------------------- search

    def _weights(self) -> np.ndarray:
        """Per served segment, the lever of the bound B [m/m]: distance in config space -> backbone motion."""
        segs = self.robot.segments
        out = []
        for s in self.served:
            beyond = sum(segs[j].length_m for j in range(s + 1, len(segs)))
            out.append((segs[s].length_m / 2.0 + beyond) / segs[s].reference_distance_m)
        return np.array(out)

    def _sample(self, rng: np.random.Generator) -> np.ndarray:
        """A configuration drawn uniformly in every served segment's workspace disk (eq. (9)) [m]."""
        r = self.radius_m * np.sqrt(rng.random(len(self.served)))
        angle = rng.uniform(-math.pi, math.pi, len(self.served))
        return np.stack([r * np.cos(angle), r * np.sin(angle)], axis=-1)

    def _search(self, start: np.ndarray, goal: np.ndarray, rng: np.random.Generator):
        """RRT-Connect between ``start`` and ``goal``; the node list start..goal, or None."""
        weights = self._weights()
        trees = [_Tree(start, weights), _Tree(goal, weights)]
        for it in range(self.max_iterations):
            grow, other = trees[it % 2], trees[1 - it % 2]
            new, _ = self._extend(grow, self._sample(rng))
            if new is None:
                continue
            target = grow.nodes[new]
            while True:                                   # connect: the other tree walks to the new node
                reached, status = self._extend(other, target)
                if status != "advanced":
                    break
            if status == "reached":
                a, b = grow.branch(new), other.branch(reached)      # both begin at the same node
                return a[::-1] + b[1:] if it % 2 == 0 else b[::-1] + a[1:]
        return None

    def _extend(self, tree: "_Tree", target: np.ndarray):
        """One step of at most ``_EXTEND_M`` of backbone motion from the nearest node towards ``target``.

        Returns ``(index, status)``: the new node and ``"reached"`` or ``"advanced"``, or
        ``(None, "trapped")`` when the step is not free.
        """
        near, dist = tree.nearest(target)
        q_near = tree.nodes[near]
        if dist <= _EXTEND_M:
            q, status = target, "reached"
        else:
            q, status = q_near + (target - q_near) * (_EXTEND_M / dist), "advanced"
        if not self._leg_free(q_near, q):
            return None, "trapped"
        return tree.add(q, near), status

    def _shortcut(self, nodes: list) -> list:
        """Greedy: from each kept node, jump to the farthest later node whose leg is free."""
        out = [nodes[0]]
        i = 0
        while i < len(nodes) - 1:
            for j in range(len(nodes) - 1, i, -1):
                if j == i + 1 or self._leg_free(nodes[i], nodes[j]):
                    out.append(nodes[j])
                    i = j
                    break
        return out


class _Tree:
    """Nodes (configurations of the served segments [m]) and parents of one RRT tree."""

    def __init__(self, root: np.ndarray, weights: np.ndarray):
        self.weights = weights
        self.nodes = [root]
        self.parents = [-1]
        self._array = root[None].copy()

    def nearest(self, q: np.ndarray) -> tuple[int, float]:
        """The node nearest to ``q`` in the metric of the bound B [m], and that distance."""
        d = np.linalg.norm(self._array - q[None], axis=-1) @ self.weights
        k = int(np.argmin(d))
        return k, float(d[k])

    def add(self, q: np.ndarray, parent: int) -> int:
        self.nodes.append(q)
        self.parents.append(parent)
        self._array = np.concatenate([self._array, q[None]])
        return len(self.nodes) - 1

    def branch(self, k: int) -> list:
        """Nodes from node ``k`` back to the root."""
        out = []
        while k >= 0:
            out.append(self.nodes[k])
            k = self.parents[k]
        return out


__all__ = ["ObstaclePlanner"]
