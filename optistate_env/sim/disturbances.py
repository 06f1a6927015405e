"""Disturbances and sensor faults: what the world does to the robot, and to its sensors, on purpose.

Two frozen, validated settings, shared by the envs (``gym.make(id, disturbances=...,
faults=...)``), the leaderboard's scenario files and the tests:

- :class:`Disturbances` act on the simulated physics only: pushes on the trunk, a payload on the
  trunk, a slippery patch of ground. Nothing tells the estimators or the MPC: they take mass and
  inertia from the robot model (pinocchio, :meth:`Kinematics.centroidal`), never from the
  simulator's ``MjModel``.
- :class:`Faults` act on the robot's sensor readings: an IMU bias step, a dead joint encoder, a
  burst of NaN readings. Everything downstream of the sensors sees them (the env's filters, the
  controller's joint readings, the observation's raw readings and ``info["inputs"]``, so a
  recording replays the faulted data); the ground truth is untouched.

:class:`DisturbanceRun` applies both through one episode (the env makes one at every reset).

Timing. The env's tick ``k`` runs the physics from ``t_k = k·dt`` to ``t_{k+1}``. A physical
disturbance window ``[a, a + d)`` is on for the ticks with ``a <= t_k < a + d``; a push begins at
the first tick with ``t_k >= t`` and lasts ``n = max(1, round(push_duration / dt))`` ticks with
the force ``F = J / (n·dt)``, so the impulse ``J`` is delivered exactly (a push due while another
is on begins when that one ends). A fault window ``[a, a + d)`` applies to the readings taken at
times ``a <= t < a + d``; an IMU bias step applies from ``a`` on.

>>> d = Disturbances.from_value({"push_every": (2.0, 4.0), "payload": 0.2})
>>> f = Faults(nan_at=5.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar, TypeVar

import numpy as np

from optistate_env.conventions import IMUReading, SensorReading

__all__ = ["DisturbanceRun", "Disturbances", "Faults", "Push"]

MAX_TIME = 3600.0  # s, the longest episode an env accepts
MAX_IMPULSE = 200.0  # N s, the largest explicit push (a 50 kg robot at 4 m/s)
_EPS = 1e-9  # s, tolerance of time comparisons (tick times are sums of 5 ms steps)

_T = TypeVar("_T", bound="_Settings")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_)
    )


class _Settings:
    """Shared construction of the two settings: ``from_value`` and the field checks."""

    _UNITS: ClassVar[dict[str, str]] = {}

    @classmethod
    def from_value(cls: type[_T], value: Any) -> _T:
        """``None`` (the defaults: nothing happens), a dict of fields, or an instance.

        Raises:
            ValueError: an unknown key (the message lists the valid ones), a value out of its
                range (the message gives the range), or anything else.
        """
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            valid = [f.name for f in fields(cls)]  # type: ignore[arg-type]
            unknown = [k for k in value if k not in valid]
            if unknown:
                raise ValueError(
                    f"{cls.__name__}: unknown key {unknown[0]!r}; expected some of {valid}"
                )
            return cls(**value)
        raise ValueError(
            f"{cls.__name__}: expected None, a dict of its fields or a {cls.__name__}, got "
            f"{value!r}"
        )

    def _fail(self, name: str, expected: str, value: Any) -> None:
        raise ValueError(f"{type(self).__name__}.{name}: expected {expected}, got {value!r}")

    def _number(self, name: str, lo: float, hi: float, *, low_open: bool = False) -> float:
        v = getattr(self, name)
        ok = _is_number(v) and math.isfinite(v) and (lo < v if low_open else lo <= v) and v <= hi
        if not ok:
            rng = f"({lo}, {hi}]" if low_open else f"[{lo}, {hi}]"
            self._fail(name, f"a number in {rng} {self._UNITS.get(name, '')}".rstrip(), v)
        object.__setattr__(self, name, float(v))
        return float(v)

    def _time_or_none(self, name: str) -> float | None:
        if getattr(self, name) is None:
            return None
        return self._number(name, 0.0, MAX_TIME)

    def _vector(self, name: str, n: int, bound: float, unit: str) -> tuple[float, ...]:
        v = getattr(self, name)
        try:
            t = tuple(v)
        except TypeError:
            t = ()
        if len(t) != n or not all(
            _is_number(x) and math.isfinite(x) and abs(x) <= bound for x in t
        ):
            self._fail(name, f"{n} numbers in [-{bound}, {bound}] {unit}", v)
        out = tuple(float(x) for x in t)
        object.__setattr__(self, name, out)
        return out

    def _window(self, name: str) -> tuple[float, float] | None:
        """None or a (start, duration) pair: start in [0, MAX_TIME], duration in (0, MAX_TIME]."""
        v = getattr(self, name)
        if v is None:
            return None
        t = _pair(v)
        if t is None or not (0.0 <= t[0] <= MAX_TIME and 0.0 < t[1] <= MAX_TIME):
            self._fail(
                name, f"None or (start, duration) s with start in [0, {MAX_TIME}] and duration "
                f"in (0, {MAX_TIME}]", v,
            )  # fmt: skip
        object.__setattr__(self, name, t)
        return t


def _pair(v: Any) -> tuple[float, float] | None:
    """``v`` as two finite floats, or None if it is not two finite numbers."""
    if isinstance(v, (str, bytes)):
        return None
    try:
        t = tuple(v)
    except TypeError:
        return None
    if len(t) != 2 or not all(_is_number(x) and math.isfinite(x) for x in t):
        return None
    return float(t[0]), float(t[1])


@dataclass(frozen=True)
class Disturbances(_Settings):
    """Physical disturbances of an episode (defaults: none).

    ================  ==================  =========================================================
     field             range, default      meaning
    ================  ==================  =========================================================
     push_every        None, or (lo, hi)   random pushes: each starts U(lo, hi) s after the last
                       with push_duration  one's start, the first U(lo, hi) s after push_start;
                       <= lo <= hi <= 3600 a uniformly random horizontal direction; drawn from
                       s; default None     the episode's generator (the env's ``np_random``)
     push_speed        [0, 1] m/s; 0.3     the whole robot's velocity change Δv of one random
                                           push: impulse ``J = push_speed × M`` (M: the
                                           simulated robot's mass, payload included)
     push_duration     [0.02, 0.5] s; 0.1  how long one push's constant force acts (every push)
     push_start        [0, 3600] s; 1.0    no random push starts before this time
     pushes            ((t, Jx, Jy), ...)  explicit pushes instead (tests, replays): start time s
                       t in [0, 3600],     and world-frame horizontal impulse N s; in time order,
                       |J| <= 200 N s;     starts at least push_duration apart; not together
                       default ()          with push_every
     payload           [0, 1]; 0           extra trunk mass as a fraction of the robot's total
                                           mass, in the simulated model only (the trunk's
                                           inertia scales with its mass)
     slip_at           None or (start,     a slippery patch in time: the ground's friction is
                       duration) s;        slip_friction for start <= t < start + duration (the
                       default None        ground under the robot while it walks over it), then
                                           restored
     slip_friction     [0.01, 1]; 0.1      the patch's sliding friction μ
    ================  ==================  =========================================================

    A push is a constant horizontal force ``F = J / duration`` on the trunk body (at its centre
    of mass, world frame) for ``push_duration``, then cleared (exact timing: the module
    docstring). :meth:`from_value` takes None, a dict of these fields or an instance.

    Raises:
        ValueError: a value out of its range (the message names the field and the range).
    """

    push_every: tuple[float, float] | None = None
    push_speed: float = 0.3
    push_duration: float = 0.1
    push_start: float = 1.0
    pushes: tuple[tuple[float, float, float], ...] = ()
    payload: float = 0.0
    slip_at: tuple[float, float] | None = None
    slip_friction: float = 0.1

    _UNITS: ClassVar[dict[str, str]] = {
        "push_speed": "m/s",
        "push_duration": "s",
        "push_start": "s",
        "payload": "(fraction of the robot's mass)",
        "slip_friction": "(friction coefficient)",
    }

    def __post_init__(self) -> None:
        self._number("push_speed", 0.0, 1.0)
        duration = self._number("push_duration", 0.02, 0.5)
        self._number("push_start", 0.0, MAX_TIME)
        self._number("payload", 0.0, 1.0)
        self._number("slip_friction", 0.01, 1.0)
        self._window("slip_at")
        every = self.push_every
        if every is not None:
            pair = _pair(every)
            if pair is None or not duration <= pair[0] <= pair[1] <= MAX_TIME:
                self._fail(
                    "push_every", f"None or (lo, hi) s with push_duration ({duration}) <= lo "
                    f"<= hi <= {MAX_TIME}", every,
                )  # fmt: skip
            object.__setattr__(self, "push_every", pair)
        self._check_pushes(duration)

    def _check_pushes(self, duration: float) -> None:
        v = self.pushes
        expected = (
            f"a sequence of (t, Jx, Jy): t in [0, {MAX_TIME}] s in time order, starts at least "
            f"push_duration ({duration} s) apart, |J| <= {MAX_IMPULSE} N s"
        )
        try:
            rows = [tuple(p) for p in v]
        except TypeError:
            self._fail("pushes", expected, v)
        out = []
        for row in rows:
            ok = len(row) == 3 and all(_is_number(x) and math.isfinite(x) for x in row)
            if not ok or not 0.0 <= row[0] <= MAX_TIME or math.hypot(row[1], row[2]) > MAX_IMPULSE:
                self._fail("pushes", expected, v)
            if out and row[0] < out[-1][0] + duration - _EPS:
                self._fail("pushes", expected, v)
            out.append(tuple(float(x) for x in row))
        if out and self.push_every is not None:
            self._fail("pushes", "() when push_every is set (random or explicit pushes)", v)
        object.__setattr__(self, "pushes", tuple(out))

    @property
    def timed(self) -> bool:
        """Whether anything happens at given times (pushes or a slip; payload is static)."""
        return self.push_every is not None or bool(self.pushes) or self.slip_at is not None


@dataclass(frozen=True)
class Faults(_Settings):
    """Sensor faults of an episode (defaults: none), applied to the readings, never to truth.

    ====================  =====================  ===================================================
     field                 range, default         meaning
    ====================  =====================  ===================================================
     imu_bias_at           None or [0, 3600] s    a bias step from this time on: the accelerometer
                                                  reads ``imu_bias`` more, the gyro ``gyro_bias``
     imu_bias              3 in [-5, 5] m/s²;     accelerometer bias step (body frame)
                           (0.5, 0.5, 0)
     gyro_bias             3 in [-1, 1] rad/s;    gyro bias step (body frame)
                           (0, 0, 0)
     encoder_dead_at       None or [0, 3600] s    a dead encoder from this time: its angle reads
                                                  the last value before the fault, its rate 0
     encoder_dead_joint    int 0..11; 2           which joint (legs FL, FR, RL, RR × (hip, thigh,
                                                  knee); 2 = FL knee)
     encoder_dead_seconds  [0.001, 60] s; 0.5     how long it stays dead
     nan_at                None or [0, 3600] s    a NaN burst from this time: every IMU reading
                                                  (orientation, gyro, accelerometer) and every
                                                  encoder angle and rate is NaN (sample times stay)
     nan_seconds           [0.001, 10] s; 0.05    how long the burst lasts
    ====================  =====================  ===================================================

    The filters reject non-finite readings and count them (``info["rejected_measurements"]``);
    the controller holds a standing PD pose while its joint readings are NaN (its
    ``input_fallbacks``); the observation holds each group's last valid value and flags it
    (``readings_valid``).

    Raises:
        ValueError: a value out of its range (the message names the field and the range).
    """

    imu_bias_at: float | None = None
    imu_bias: tuple[float, float, float] = (0.5, 0.5, 0.0)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    encoder_dead_at: float | None = None
    encoder_dead_joint: int = 2
    encoder_dead_seconds: float = 0.5
    nan_at: float | None = None
    nan_seconds: float = 0.05

    _UNITS: ClassVar[dict[str, str]] = {"encoder_dead_seconds": "s", "nan_seconds": "s"}

    def __post_init__(self) -> None:
        for name in ("imu_bias_at", "encoder_dead_at", "nan_at"):
            self._time_or_none(name)
        self._vector("imu_bias", 3, 5.0, "m/s²")
        self._vector("gyro_bias", 3, 1.0, "rad/s")
        j = self.encoder_dead_joint
        if not (isinstance(j, (int, np.integer)) and not isinstance(j, (bool, np.bool_))):
            self._fail("encoder_dead_joint", "an int in [0, 11]", j)
        if not 0 <= j <= 11:
            self._fail("encoder_dead_joint", "an int in [0, 11]", j)
        object.__setattr__(self, "encoder_dead_joint", int(j))
        self._number("encoder_dead_seconds", 0.001, 60.0)
        self._number("nan_seconds", 0.001, 10.0)

    @property
    def timed(self) -> bool:
        """Whether any fault is scheduled."""
        return any(t is not None for t in (self.imu_bias_at, self.encoder_dead_at, self.nan_at))


@dataclass(frozen=True)
class Push:
    """One push as applied: ``time`` (s, the tick its force began) and ``impulse_w`` (2,), N s,
    world-frame horizontal impulse; ``ticks`` of force ``impulse_w / (ticks · dt)``."""

    time: float
    impulse_w: tuple[float, float]
    ticks: int


def _inside(t: float, start: float, duration: float) -> bool:
    return start - _EPS <= t < start + duration - _EPS


class DisturbanceRun:
    """One episode of :class:`Disturbances` and :class:`Faults` on a world.

    Args:
        disturbances, faults: the settings.
        world: the :class:`~optistate_env.sim.world.World` (reset for this episode); its hooks
            set and clear the trunk force and the ground's friction.
        dt: the tick, s (the env's step; the physics runs several steps a tick).
        rng: the generator of random pushes (the episode's; needed only with ``push_every``).

    Call :meth:`before_tick` with each tick's start time before the physics runs, and pass each
    reading through :meth:`reading`. :attr:`pushes` lists the pushes begun so far, in order.
    """

    def __init__(
        self,
        disturbances: Disturbances,
        faults: Faults,
        world: Any,
        dt: float,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.disturbances = d = disturbances
        self.faults = faults
        self.world = world
        self.dt = float(dt)
        if d.push_every is not None and rng is None:
            raise ValueError("DisturbanceRun: push_every needs a generator (rng)")
        self.rng = rng
        self.pushes: list[Push] = []
        self.pushing = False  # a push force is on during the current tick
        self.slipping = False
        self._ticks = max(1, round(d.push_duration / self.dt))
        self._left = 0  # ticks of the current push still to run
        self._explicit = list(d.pushes)
        self._next = self._draw(d.push_start) if d.push_every is not None else self._take()
        self._last_q: float | None = None  # the dead joint's last reading before its fault
        self._held_q: float | None = None

    # -- physics ------------------------------------------------------------------------------
    def _take(self) -> tuple[float, np.ndarray] | None:
        if not self._explicit:
            return None
        t, jx, jy = self._explicit.pop(0)
        return t, np.array([jx, jy])

    def _draw(self, after: float) -> tuple[float, np.ndarray]:
        """The next random push: U(lo, hi) s after ``after``, direction U(0, 2π)."""
        assert self.rng is not None and self.disturbances.push_every is not None
        lo, hi = self.disturbances.push_every
        t = after + float(self.rng.uniform(lo, hi))
        phi = float(self.rng.uniform(0.0, 2.0 * math.pi))
        j = self.disturbances.push_speed * self.world.total_mass
        return t, j * np.array([math.cos(phi), math.sin(phi)])

    def before_tick(self, t: float) -> bool:
        """Set the world's trunk force and ground friction for the tick starting at ``t`` (s);
        returns whether a push force is on during it."""
        d = self.disturbances
        if self._left == 0:
            if self.pushing:
                self.world.clear_trunk_force()
                self.pushing = False
            nxt = self._next
            if nxt is not None and t >= nxt[0] - _EPS:
                impulse = nxt[1]
                force = impulse / (self._ticks * self.dt)
                self.world.set_trunk_force(np.array([force[0], force[1], 0.0]))
                self.pushes.append(Push(t, (float(impulse[0]), float(impulse[1])), self._ticks))
                self._left = self._ticks
                self._next = self._draw(nxt[0]) if d.push_every is not None else self._take()
        if self._left > 0:
            self._left -= 1
            self.pushing = True
        if d.slip_at is not None:
            slip = _inside(t, *d.slip_at)
            if slip != self.slipping:
                self.world.set_ground_friction(d.slip_friction if slip else None)
                self.slipping = slip
        return self.pushing

    # -- sensors ------------------------------------------------------------------------------
    def reading(self, r: SensorReading) -> SensorReading:
        """``r`` with the faults due at its time (a new reading; ``r`` itself is not changed)."""
        f, t = self.faults, r.time
        imu, q, dq = r.imu, r.q, r.dq
        if f.imu_bias_at is not None and t >= f.imu_bias_at - _EPS:
            imu = replace(
                imu,
                gyro_b=np.asarray(imu.gyro_b) + np.asarray(f.gyro_bias),
                accel_b=np.asarray(imu.accel_b) + np.asarray(f.imu_bias),
            )
        if f.encoder_dead_at is not None:
            j = f.encoder_dead_joint
            if _inside(t, f.encoder_dead_at, f.encoder_dead_seconds):
                if self._held_q is None:
                    self._held_q = float(q[j]) if self._last_q is None else self._last_q
                q, dq = np.array(q, dtype=float), np.array(dq, dtype=float)
                q[j], dq[j] = self._held_q, 0.0
            else:
                self._last_q = float(q[j])
        if f.nan_at is not None and _inside(t, f.nan_at, f.nan_seconds):
            nan = np.nan
            imu = IMUReading(imu.time, np.full(4, nan), np.full(3, nan), np.full(3, nan),
                             np.full(3, nan))  # fmt: skip
            q, dq = np.full(12, nan), np.full(12, nan)
        if imu is r.imu and q is r.q and dq is r.dq:
            return r
        return SensorReading(r.time, imu, q, dq)
