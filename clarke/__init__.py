"""The Python client for scripts and notebooks: `clarke.connect()` gives a `Robot` (goto, wait_settled, state, subscribe, status).

::

    import clarke

    with clarke.connect(robot="demo", endpoint="tcp/127.0.0.1:7447") as robot:
        robot.goto({0: (0.004, -0.002)}, bend={1: (1.0, 0.5)})   # Clarke [m]; arc (phi, theta) [rad]
        robot.wait_settled()                                      # the motion is over, measured at the goals
        print(robot.state()[0].clarke)                            # latest measured [m], with ages [s]

See docs/client.md. :class:`Robot` is the client, :func:`connect` opens one.
"""

from common.errors import ClarkeError

from .client import GotoRefused, Robot, SettleTimeout, Subscription, connect
from .state import Arc, Sample, SegmentState

__all__ = ["Arc", "ClarkeError", "GotoRefused", "Robot", "Sample", "SegmentState", "SettleTimeout", "Subscription",
           "connect"]
