"""The twin's clock: a physics thread that steps the plant in real time and runs loops in it.

:class:`RealtimeTwin` owns the only thread that touches the :class:`TwinPlant`. Emulators and
test helpers register loops with :meth:`RealtimeTwin.add_loop`; each loop is called in the
physics thread, at its own rate, with ``(t_s, plant)`` before the physics step at simulated time
``t_s``, so that every read and write of the plant happens in that thread. Other threads see the
plant through :meth:`RealtimeTwin.snapshot` and hand commands to their loop through their own
lock-protected slot. A loop that returns True has ended: it is not called again. After each
step the thread records the state (:class:`~.plant.StateRecorder`); :meth:`RealtimeTwin.snapshot`
builds the :class:`PlantState` of that record at most once, when someone asks for it.

Pacing (``realtime=True``): step ``n`` is due at wall time ``t0 + n/physics_hz`` (absolute
deadlines, so sleep jitter does not accumulate). A late thread steps without sleeping until it
has caught up; once it is more than ``max_lag_s`` behind, it counts an *overrun*, logs it and
resynchronizes ``t0`` (simulated time then lags wall time by the lost interval). With
``realtime=False`` it steps as fast as it can.

Failures are never silent: an exception in a loop or in the step (e.g. a MuJoCo warning, see
:meth:`TwinPlant.step`) stops the thread, and :meth:`RealtimeTwin.stop` and
:meth:`RealtimeTwin.check` raise :class:`TwinFailure` with the simulated time and the loop.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .plant import PlantState, StateRecorder, TwinPlant

LoopFn = Callable[[float, TwinPlant], bool | None]

_log = logging.getLogger(__name__)


class TwinFailure(RuntimeError):
    """The physics thread stopped on an exception (its ``__cause__``)."""


@dataclass
class _Loop:
    name: str
    fn: LoopFn
    period_s: float
    next_t_s: float
    calls: int = 0


def _positive_rate(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0 (got {value!r})")
    return float(value)


class RealtimeTwin:
    """Steps ``plant`` at ``physics_hz`` (Hz) in its own thread, paced to the wall clock when
    ``realtime``; ``max_lag_s`` (s) is how far behind it may fall before it resynchronizes.

    ``physics_hz`` must match the plant's timestep (``1/plant.timestep_s``).
    """

    def __init__(self, plant: TwinPlant, *, physics_hz: float = 1000.0, realtime: bool = True,
                 max_lag_s: float = 0.05) -> None:
        physics_hz = _positive_rate("physics_hz", physics_hz)
        if abs(physics_hz * plant.timestep_s - 1.0) > 1e-9:
            raise ValueError(f"physics_hz ({physics_hz}) must be 1/plant.timestep_s "
                             f"({1.0 / plant.timestep_s})")
        self.plant = plant
        self.physics_hz = physics_hz
        self.realtime = bool(realtime)
        self.max_lag_s = _positive_rate("max_lag_s", max_lag_s)
        self._dt_s = 1.0 / physics_hz
        self._lock = threading.Lock()
        self._loops: tuple[_Loop, ...] = ()
        self._recorder = StateRecorder(plant)  # under the lock
        self._overruns = 0
        self._steps = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._failure: tuple[str, BaseException] | None = None

    # -- configuration ---------------------------------------------------------------------

    def add_loop(self, rate_hz: float, fn: LoopFn, *, name: str | None = None) -> None:
        """Call ``fn(t_s, plant)`` in the physics thread every ``1/rate_hz`` s of simulated time,
        before the step at ``t_s``, until it returns True; the first call is at the current
        simulated time (at :meth:`start` for loops added before it).

        ``rate_hz`` may not exceed ``physics_hz``. Loops run in the order they were added;
        :meth:`snapshot` called inside a loop returns the state at ``t_s``. May be called while
        the twin runs.
        """
        rate_hz = _positive_rate("rate_hz", rate_hz)
        if rate_hz > self.physics_hz * (1.0 + 1e-9):
            raise ValueError(f"rate_hz ({rate_hz}) exceeds physics_hz ({self.physics_hz})")
        label = name or getattr(fn, "__qualname__", repr(fn))
        with self._lock:
            loop = _Loop(label, fn, 1.0 / rate_hz, self._recorder.t_s)
            self._loops = (*self._loops, loop)

    # -- life cycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Start the physics thread (once)."""
        if self._thread is not None:
            raise RuntimeError("RealtimeTwin.start(): already started")
        with self._lock:
            self._recorder.record()  # the plant may have been placed since construction
            for loop in self._loops:
                loop.next_t_s = self._recorder.t_s
        self._thread = threading.Thread(target=self._run, name="twin-physics", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop and join the physics thread; idempotent. Raises :class:`TwinFailure` if the thread
        stopped on an exception (every call does)."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()
        self.check()

    def check(self) -> None:
        """Raise :class:`TwinFailure` if the physics thread has stopped on an exception."""
        with self._lock:
            failure = self._failure
        if failure is not None:
            message, cause = failure
            raise TwinFailure(message) from cause

    def __enter__(self) -> RealtimeTwin:
        self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()

    # -- observation ---------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        """True while the physics thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def snapshot(self) -> PlantState:
        """The latest plant state (after the latest step); thread-safe, its arrays are copies."""
        with self._lock:
            return self._recorder.state()

    @property
    def time_s(self) -> float:
        """Simulated time of :meth:`snapshot`, s."""
        with self._lock:
            return self._recorder.t_s

    @property
    def overruns(self) -> int:
        """How many times the thread fell more than ``max_lag_s`` behind and resynchronized."""
        with self._lock:
            return self._overruns

    @property
    def steps(self) -> int:
        """Physics steps taken."""
        with self._lock:
            return self._steps

    def loop_calls(self) -> dict[str, int]:
        """Calls so far of each loop, by name."""
        with self._lock:
            return {loop.name: loop.calls for loop in self._loops}

    # -- physics thread --------------------------------------------------------------------------

    def _run(self) -> None:
        plant, dt = self.plant, self._dt_s
        half_step = 0.5 * dt
        where = "step"
        t_s = self._recorder.t_s
        t0_wall = time.perf_counter()
        n = 0
        try:
            while not self._stop.is_set():
                t_s = float(plant.data.time)
                for loop in self._loops:
                    if t_s >= loop.next_t_s - half_step:
                        where = f"loop {loop.name!r}"
                        ended = loop.fn(t_s, plant)
                        loop.calls += 1
                        loop.next_t_s = math.inf if ended is True else loop.next_t_s + loop.period_s
                where = "step"
                plant.step()
                n += 1
                with self._lock:
                    self._recorder.record()
                    self._steps = n
                if not self.realtime:
                    continue
                lag_s = time.perf_counter() - (t0_wall + n * dt)
                if lag_s < 0.0:
                    time.sleep(-lag_s)
                elif lag_s > self.max_lag_s:
                    with self._lock:
                        self._overruns += 1
                    _log.warning("twin physics %.1f ms behind the wall clock at t = %.3f s: "
                                 "resynchronizing", 1e3 * lag_s, plant.data.time)
                    t0_wall = time.perf_counter() - n * dt
        except BaseException as exc:  # re-raised by stop()/check()
            with self._lock:
                self._failure = (f"twin physics thread stopped at t = {t_s:.4f} s in {where}: "
                                 f"{type(exc).__name__}: {exc}", exc)


def hold_joints(twin: RealtimeTwin, eta_rad, kp: float, kd: float, *,
                rate_hz: float | None = None) -> None:
    """Hold the arm at ``eta_rad`` (rad) with a joint PD, τ = kp·(η_ref − η) − kd·η̇
    (``kp`` in N·m/rad, ``kd`` in N·m·s/rad), as a loop of ``twin`` at ``rate_hz`` (default: the
    physics rate). For tests and demos in which nothing else drives the arm."""
    eta_ref = np.array(eta_rad, dtype=float)
    if eta_ref.shape != (twin.plant.n_joints,) or not np.all(np.isfinite(eta_ref)):
        raise ValueError(f"eta_rad must be {twin.plant.n_joints} finite angles (got {eta_rad!r})")
    for name, gain in (("kp", kp), ("kd", kd)):
        if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not (
                math.isfinite(gain) and gain >= 0):
            raise ValueError(f"{name} must be a finite number >= 0 (got {gain!r})")

    def hold(t_s: float, plant: TwinPlant) -> None:
        state = twin.snapshot()
        plant.set_joint_torques(kp * (eta_ref - state.eta_rad) - kd * state.eta_dot_rad_s)

    twin.add_loop(twin.physics_hz if rate_hz is None else rate_hz, hold, name="hold_joints")
