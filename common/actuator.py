"""Simulated actuators: one PT1 element per joint with noisy measurement (Sec. VI).

Continuous model, per joint: :math:`T_1\\dot y + y = u` (Table I demo: :math:`T_1` = 200 ms).
Exact discretization with zero-order hold at step :math:`T_s`:

.. math:: y_{k+1} = a\\,y_k + (1 - a)\\,u_k,\\qquad a = e^{-T_s/T_1}.

Held for m steps, the input's response is exact in closed form (the recursion is a geometric
series in :math:`a`), so a simulation that wakes up late can catch up in one step:

.. math:: y_{k+m} = a^m\\,y_k + (1 - a^m)\\,u_k,\\qquad m = 0, 1, 2, \\ldots

What a sensor reports is :math:`y_k + b + w_k` with :math:`w_k \\sim \\mathcal{U}[-A, A]` independent per
joint and sample (demo: A = 0.1 mm), drawn from a seeded generator.

Constant joint bias. :math:`b` [m] per joint (default 0) is an offset between what the actuator
holds and where the tendon really is (tendon slack, friction): the joint's position is the PT1
state plus :math:`b`, :math:`\\rho_k = y_k + b`, and that is what the sensor measures. The
Clarke coordinates see only its part in the image of the decoder, :math:`E b` (encoder eq. (5));
the rest, :math:`(I - D E) b` (with the decoder D of eq. (6)), including the common mode
:math:`\\bar b = \\tfrac{1}{n}\\sum_i b_i` that breaks the displacement constraint eq. (3), stays in the
joints whatever a controller on the manifold commands. :func:`joint_bias_from_spec` reads the
shorthand of ``clarke simulate --joint-bias-m`` and the setting ``sim_joint_bias_m``.
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

from .errors import ValidationError
from .validate import finite_array, non_negative, positive

#: Largest constant joint bias [m] a simulated plant accepts: 10 mm, about the reach of a
#: joint of the paper's robot (d phi_max = 20.9 mm); more is a broken tendon, not slack.
MAX_JOINT_BIAS_M = 0.01


def joint_bias_from_spec(joint_counts, spec, name: str = "joint_bias_m") -> np.ndarray | None:
    """Every joint's constant bias [m], stacked over segments (base first), from its shorthand.

    ``spec`` is None or empty (no bias: returns None), one number (that bias on joint 0 of every
    segment, the others 0), or one number per joint of the robot (``sum(joint_counts)``, stacked
    over segments); a string holds the numbers separated by commas (``"0.0005"``). ``joint_counts`` are the segments' joint counts n_s. Returns an array of
    shape ``(sum(joint_counts),)``.

    Raises ValidationError naming ``name`` for a value that is not a finite number with
    :math:`|b| \\le` :data:`MAX_JOINT_BIAS_M`, or for a wrong count.
    """
    if spec is None:
        return None
    if isinstance(spec, str):
        try:
            spec = [float(x) for x in spec.split(",") if x.strip()]
        except ValueError:
            raise ValidationError(f"{name} must be numbers of metres separated by commas, got {spec!r:.80}") from None
    values = [spec] if isinstance(spec, Real) else list(spec)
    if not values:
        return None
    total = int(sum(joint_counts))
    for x in values:
        if isinstance(x, bool) or not isinstance(x, Real) or not (
                math.isfinite(float(x)) and abs(float(x)) <= MAX_JOINT_BIAS_M):
            raise ValidationError(f"{name} must be finite numbers of metres with |b| <= {MAX_JOINT_BIAS_M:g} m, "
                                  f"got {x!r:.80}")
    if len(values) == 1:
        out = np.zeros(total)
        out[np.cumsum([0] + list(joint_counts))[:-1]] = float(values[0])
        return out
    if len(values) != total:
        raise ValidationError(f"{name} must be one number (joint 0 of every segment) or one per joint of the robot "
                              f"({total} = {' + '.join(str(int(n)) for n in joint_counts)}), got {len(values)}")
    return np.array(values, dtype=np.float64)


class PT1Actuators:
    """A bank of PT1 actuators of shape ``(..., n)`` (e.g. ``(segments, joints)``).

    Parameters
    ----------
    initial_position_m : array_like, shape (..., n)
        :math:`y_0` [m]; also fixes the bank's shape.
    time_constant_s : float
        :math:`T_1` [s], > 0.
    sample_time_s : float
        Step :math:`T_s` [s], > 0.
    noise_amplitude_m : float
        A [m], >= 0.
    rng : numpy.random.Generator, optional
        Noise source; required when A > 0.
    bias_m : array_like, optional
        Constant joint bias :math:`b` [m], the bank's shape (module docstring); default none.
        :attr:`position_m` stays the PT1 state y; :attr:`joint_position_m` is :math:`y + b`.
    """

    def __init__(self, initial_position_m, time_constant_s: float, sample_time_s: float,
                 noise_amplitude_m: float = 0.0, rng: np.random.Generator | None = None, bias_m=None):
        self.position_m = finite_array("initial_position_m", initial_position_m).copy()
        self.bias_m = None
        if bias_m is not None:
            bias = finite_array("bias_m", bias_m)
            if bias.shape != self.position_m.shape:
                raise ValidationError(f"bias_m must have shape {self.position_m.shape}, got {bias.shape}")
            self.bias_m = bias.copy() if np.any(bias) else None
        self.time_constant_s = positive("time_constant_s", time_constant_s)
        self.sample_time_s = positive("sample_time_s", sample_time_s)
        self.noise_amplitude_m = non_negative("noise_amplitude_m", noise_amplitude_m)
        if self.noise_amplitude_m > 0 and rng is None:
            raise ValidationError("rng is required when noise_amplitude_m > 0")
        self.rng = rng
        self.pole = float(np.exp(-self.sample_time_s / self.time_constant_s))

    def step(self, command_m, steps: int = 1) -> np.ndarray:
        """Hold ``command_m`` (shape of the bank) [m] for ``steps`` steps; returns the new position.

        .. math:: y \\leftarrow a^m\\,y + (1 - a^m)\\,u,\\qquad a = e^{-T_s/T_1},\\; m = \\text{steps}

        exact for a held input at any m (the same as m single steps, up to rounding); m = 0
        leaves the position unchanged. ``steps`` must be an integer >= 0.
        """
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise ValidationError(f"steps must be an integer >= 0, got {steps!r}")
        u = np.asarray(command_m, dtype=np.float64)
        if u.shape != self.position_m.shape:
            raise ValidationError(f"command_m must have shape {self.position_m.shape}, got {u.shape}")
        if not np.isfinite(u).all():
            finite_array("command_m", u)
        decay = self.pole if steps == 1 else self.pole ** int(steps)
        self.position_m *= decay
        self.position_m += (1.0 - decay) * u
        return self.position_m

    @property
    def joint_position_m(self) -> np.ndarray:
        """Where the joints really are [m]: the PT1 state plus the bias, :math:`y + b` (a copy)."""
        return self.position_m.copy() if self.bias_m is None else self.position_m + self.bias_m

    def measure(self) -> np.ndarray:
        """The position as a sensor reports it: the joint position :math:`y + b` plus uniform noise [m]."""
        y = self.position_m if self.bias_m is None else self.position_m + self.bias_m
        if self.noise_amplitude_m == 0.0:
            return y.copy() if y is self.position_m else y
        a = self.noise_amplitude_m
        return y + self.rng.uniform(-a, a, self.position_m.shape)


class PT1Joints:
    """One segment's PT1 actuators in plain floats: :class:`PT1Actuators` for a service that steps
    a few joints every sample (the stand-in plant at 1 kHz, issue 12).

    The same law and the same values: ``step(u)`` is :math:`y \\leftarrow a y + (1 - a) u` with
    :math:`a = e^{-T_s/T_1}`, and ``measure()`` adds the noise a :class:`PT1Actuators` of the same
    generator adds, drawn ``block`` samples at a time (a Generator's uniform draws in one call
    are the draws of successive calls, so the stream is the same; unit-tested). Targets and
    positions are lists of n floats.
    """

    def __init__(self, n: int, time_constant_s: float, sample_time_s: float, noise_amplitude_m: float = 0.0,
                 rng: np.random.Generator | None = None, block: int = 256):
        self._bank = PT1Actuators(np.zeros(n), time_constant_s, sample_time_s, noise_amplitude_m, rng)
        self.n, self.pole = n, self._bank.pole
        self.position_m = [0.0] * n
        self._block, self._noise, self._next = block, [], 0

    def step(self, command_m) -> None:
        """Hold ``command_m`` (n finite floats [m]) for one step."""
        a, b = self.pole, 1.0 - self.pole
        self.position_m = [y * a + b * float(u) for y, u in zip(self.position_m, command_m, strict=True)]

    def measure(self) -> list[float]:
        """The position as a sensor reports it: true position plus uniform noise [m]."""
        amplitude = self._bank.noise_amplitude_m
        if amplitude == 0.0:
            return list(self.position_m)
        if self._next == len(self._noise):
            self._noise = self._bank.rng.uniform(-amplitude, amplitude, (self._block, self.n)).tolist()
            self._next = 0
        noise = self._noise[self._next]
        self._next += 1
        return [y + e for y, e in zip(self.position_m, noise)]
