"""Components of another lab for clarke-framework, shipped as a package of their own (issue 21, section 6).

- :mod:`lab_components.lqr`: :class:`~lab_components.lqr.LqrController`, a discrete LQR with
  integral action and delay states on the manifold (entry point ``lqr`` of ``clarke.controllers``);
- :mod:`lab_components.obstacle_planner`: :class:`~lab_components.obstacle_planner.ObstaclePlanner`,
  a collision-free path around the robot file's spheres (entry point ``obstacle`` of ``clarke.planners``).

The package is a plug-in: it is installed beside clarke-framework and does not list it as a
dependency. The controller needs nothing but its context; the planner imports the framework's
public modules at run time (``common.obstacles``, ``common.kinematics``,
``common.planner_components``), as any lab's planner would. Nothing in the project imports it.
"""
