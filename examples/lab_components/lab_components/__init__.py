"""Components of another lab for clarke-framework, shipped as a package of their own (issue 21, section 6).

- :mod:`lab_components.lqr`: :class:`~lab_components.lqr.LqrController`, a discrete LQR with
  integral action and delay states on the manifold (entry point ``lqr`` of ``clarke.controllers``).

Nothing here imports clarke-framework: a component gets everything it needs from the context
its host passes to the constructor.
"""
