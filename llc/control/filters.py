"""Two real-time filters of the LLC's joint law: lead compensation and positive load feedback.

Both run once per joint per PWM period (``llc.pwm_hz``, 80 Hz: T = 12.5 ms) inside the tick,
so each ``step`` is a handful of float operations on per-joint state held in lists allocated
at construction: no container, tuple or object is created per call (CPython still boxes the
floats it computes; nothing else is allocated).

Lead compensation (seed section 7.1.3, Figures 40-42)
-----------------------------------------------------
    C(s) = (s/z + 1) / (s/p + 1),   z = 35 rad/s, p = 85 rad/s by default.

Units: the seed states them in rad/s ("a zero at -35 rad/sec (5.6 Hz) and a pole at -85
rad/sec (13.5 Hz)"), so z and p here are angular frequencies in rad/s, not Hz.

C(s) = 1 + (p/z - 1) * s/(s + p): the seed's "filtered proportional plus derivative" -- the
error itself plus a first-order high-pass (a filtered derivative) of it with gain p/z - 1.
The filter is realised in exactly that parallel form, y = e + d with d the derivative part,
because it makes three properties structural rather than numerical:
  * DC gain exactly 1: d is driven only by the change of the error, so a constant error
    leaves d decaying to 0 and y == e (d is snapped to 0 below 1e-15, i.e. exactly e).
  * bumpless switching: "off" stops feeding error changes into d and lets d decay with the
    filter's own pole -- which is also what the enabled filter does while the error holds
    still. So switching on or off never moves the output by itself; only error changes
    do. When off and decayed, the output is the error, bit for bit (the plain P law).
  * retuning z or p at run time keeps d (it is in output units), so it is bumpless too.

Discretisation: bilinear (Tustin) with frequency pre-warping at w_m = sqrt(z*p) (54.5 rad/s),
the frequency of the lead's maximum phase, asin((p-z)/(p+z)) = 24.6 deg:
    s <- k (1 - q)/(1 + q),  q = z^-1,  k = w_m / tan(w_m T / 2)   (153.8 /s at 80 Hz).
Tustin maps the continuous frequency axis monotonically onto the discrete one, so it keeps
the DC gain (1), the high-frequency gain (p/z, reached at Nyquist) and the value of the peak
phase lead exactly; pre-warping at w_m also keeps the peak where the designer put it (the
plain 2/T Tustin moves it to 52.6 rad/s). Matched pole-zero (e^{-zT}, e^{-pT}) was rejected:
its magnitude is closer near the pole, but at 80 Hz it loses 2 deg of the 24.6 deg peak lead
and moves it to 50 rad/s -- and the phase lead is the whole point of a lead compensator.

Near Nyquist: at 80 Hz Nyquist is pi*80 = 251 rad/s and the pole (85 rad/s) sits at a third
of it. Tustin squeezes the infinite continuous axis into [0, 251): below w_m the discrete
magnitude is up to 0.8 % low, above it runs ahead of C(jw) (+2.1 % at 85 rad/s, +5.6 % near
150-200 rad/s, +4.6 % at Nyquist where it reaches p/z = 2.43 against the continuous 2.32),
and the phase lead falls to 0 at Nyquist instead of 10.8 deg. The noise gain never exceeds
the continuous design's own asymptote p/z, so this is benign. What cannot be tolerated is a
pole the update rate cannot represent: when p > k the discrete pole (k-p)/(k+p) goes negative
and the filter rings at Nyquist (every other sample), so such a configuration (and any pre-
warp frequency at or above Nyquist) is refused with a ValueError. Note for the loop designer:
the 80 Hz sample-and-hold itself costs about w*T/2 of phase (19.5 deg at 54.5 rad/s), nearly
all of the lead's 24.6 deg; that is a property of the joint rate, not of this filter.

Step response: the discrete output of the first period is b0 = 1 + (p/z - 1) k/(k + p) =
1.92 at 80 Hz, not the continuous instantaneous jump p/z = 2.43 (reached as T -> 0; 2.42 at
8 kHz). The output is held as a duty for the whole period, and 1.92 is close to the 1.88 the
continuous response averages over that first period. It then settles to 1 with the discrete
pole 0.288 per period (about 4 periods to 1 %).

Positive load feedback (seed section 7.1.4)
-------------------------------------------
    torque = G_f * k_joint * (F_lp . d_joint),   0 <= G_f <= 1

F is the leg's foot force from its strain gages (N, in the leg frame the gages give), d a
configured unit direction per joint (normalised when set), k_joint a configured lever/scale
(N m per N; its sign sets which way the joint pushes). G_f > 1 is refused: the seed limits the
discussion to G_f <= 1, beyond which stability needs a free mass and passive damping. G_f = 0
(the default) returns exactly 0.0. F_lp is the projection F . d through a first-order low-pass
(time constant tau, default 5 ms) discretised exactly for a sample-and-hold input,
alpha = 1 - exp(-T/tau): unconditionally stable, step samples exactly 1 - exp(-nT/tau), and
tau -> 0 is a pass-through. At 80 Hz a 5 ms tau gives alpha = 0.92, i.e. it only trims strain
noise between samples; anything above 40 Hz has already aliased at sampling and must be
removed before the ADC (or the filter stepped at the sampling rate: ``update_hz``). Filtering
the projection rather than the vector is the same thing for a fixed direction (the filter is
linear), costs one state instead of three, and makes a run-time change of direction smooth.
An optional gain slew (``gain_slew_per_s``, default off) ramps G_f changes so that switching
load feedback on under load does not step the torque.

Bad inputs: a NaN, an infinity or a magnitude above ``max_abs_input`` (1e6, far beyond any
error in rad or force in N; it also keeps the arithmetic far from overflow) is refused with a
ValueError naming the joint, and that joint's state is left untouched, so one bad sample
neither poisons the filter (a NaN in a recursive state never leaves) nor yields a finite but
meaningless torque. The joint law validates its sensors first (its safety rules); this
is the last guard. One chained comparison per input, so it costs nothing measurable.

``python -m llc.control.filters`` prints the median cost of one ``step`` of each filter.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence

__all__ = ["DEFAULT_POLE_RAD_S", "DEFAULT_ZERO_RAD_S", "LeadCompensator", "LoadFeedback"]

DEFAULT_ZERO_RAD_S = 35.0  # seed 7.1.3: zero at -35 rad/s (5.6 Hz)
DEFAULT_POLE_RAD_S = 85.0  # seed 7.1.3: pole at -85 rad/s (13.5 Hz)
DEFAULT_JOINTS = 24
DEFAULT_FORCE_TAU_S = 0.005  # a few ms: strain-gage noise, not the load dynamics
MAX_ABS_INPUT = 1.0e6

# Below this the lead's derivative part is set to exactly 0, so a decayed filter returns
# the error bit for bit and the state never crawls through denormals. Absolute, in error
# units (rad): 12 orders below a potentiometer count.
_SNAP = 1.0e-15


def _check_rate(update_hz: float) -> float:
    rate = float(update_hz)
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"update rate must be a positive finite frequency in Hz, got {update_hz!r}")
    return rate


def _check_joints(joints: int) -> int:
    if isinstance(joints, bool) or not isinstance(joints, int) or joints < 1:
        raise ValueError(f"joints must be a positive int, got {joints!r}")
    return joints


class _PerJoint:
    """Per-joint state in preallocated lists, indexed by joint number."""

    _joints: int

    @property
    def joints(self) -> int:
        return self._joints

    def _joint(self, joint: int) -> int:
        if not 0 <= joint < self._joints:
            raise IndexError(f"joint {joint} out of range 0..{self._joints - 1}")
        return joint


class LeadCompensator(_PerJoint):
    """Per-joint lead compensation of the position error, Tustin pre-warped at sqrt(z*p).

    Off for every joint by default; ``enable(joint, on)`` switches it at run time, bumplessly.
    ``step(joint, error)`` is the real-time call, once per joint per PWM period.
    """

    __slots__ = (
        "_a",
        "_d",
        "_enabled",
        "_gc",
        "_joints",
        "_max_abs",
        "_params",
        "_prev",
        "_primed",
        "period_s",
    )

    def __init__(
        self,
        update_hz: float,
        joints: int = DEFAULT_JOINTS,
        zero_rad_s: float = DEFAULT_ZERO_RAD_S,
        pole_rad_s: float = DEFAULT_POLE_RAD_S,
        prewarp_rad_s: float | None = None,
        max_abs_input: float = MAX_ABS_INPUT,
    ) -> None:
        self.period_s = 1.0 / _check_rate(update_hz)
        self._joints = _check_joints(joints)
        self._max_abs = float(max_abs_input)
        n = self._joints
        # Coefficients per joint, so joints can be tuned apart; state per joint.
        self._a = [0.0] * n  # discrete pole (k - p)/(k + p)
        self._gc = [0.0] * n  # (p/z - 1) * k/(k + p): output kick per unit error change
        self._params: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * n  # z, p, prewarp
        self._d = [0.0] * n  # derivative part of the output, in error units
        self._prev = [0.0] * n  # previous error
        self._primed = [False] * n  # False until the first step after construction/reset
        self._enabled = [False] * n
        for j in range(n):
            self.configure(j, zero_rad_s, pole_rad_s, prewarp_rad_s)

    def configure(
        self,
        joint: int,
        zero_rad_s: float = DEFAULT_ZERO_RAD_S,
        pole_rad_s: float = DEFAULT_POLE_RAD_S,
        prewarp_rad_s: float | None = None,
    ) -> None:
        """Set joint's zero and pole (rad/s) and pre-warp frequency (default sqrt(z*p)).

        Not real-time (a tan and a sqrt). Bumpless: the filter's state is kept in output
        units, so the output only starts following the new dynamics.
        """
        j = self._joint(joint)
        z = float(zero_rad_s)
        p = float(pole_rad_s)
        if not (math.isfinite(z) and math.isfinite(p) and 0.0 < z < p):
            raise ValueError(f"joint {j}: a lead needs 0 < zero < pole (rad/s), got zero={z}, pole={p}")
        w = math.sqrt(z * p) if prewarp_rad_s is None else float(prewarp_rad_s)
        nyquist = math.pi / self.period_s
        if not (math.isfinite(w) and 0.0 < w < nyquist):
            raise ValueError(
                f"joint {j}: pre-warp frequency {w} rad/s must lie in (0, Nyquist = {nyquist:.1f} rad/s)"
            )
        k = w / math.tan(0.5 * w * self.period_s)
        if p > k:
            raise ValueError(
                f"joint {j}: pole {p} rad/s is too close to Nyquist ({nyquist:.1f} rad/s) at "
                f"{1.0 / self.period_s:g} Hz: the discrete pole would be negative and ring at "
                f"Nyquist; lower the pole or raise the update rate"
            )
        self._a[j] = (k - p) / (k + p)
        self._gc[j] = (p / z - 1.0) * (k / (k + p))
        self._params[j] = (z, p, w)

    def params(self, joint: int) -> tuple[float, float, float]:
        """(zero, pole, pre-warp frequency), all rad/s."""
        return self._params[self._joint(joint)]

    def coefficients(self, joint: int) -> tuple[float, float, float]:
        """(b0, b1, a1) of H(q) = (b0 + b1 q)/(1 + a1 q), q = z^-1, for analysis and tests."""
        j = self._joint(joint)
        a = self._a[j]
        gc = self._gc[j]
        return 1.0 + gc, -(a + gc), -a

    def response(self, joint: int, omega_rad_s: float) -> complex:
        """H(e^{j w T}) evaluated analytically from the joint's coefficients (parallel form)."""
        j = self._joint(joint)
        q = complex(math.cos(omega_rad_s * self.period_s), -math.sin(omega_rad_s * self.period_s))
        return 1.0 + self._gc[j] * (1.0 - q) / (1.0 - self._a[j] * q)

    def bibo_gain(self, joint: int, switching: bool = False) -> float:
        """Bound on |output| / max|input|.

        Left on (or off): the sum of |impulse response|, which is tight. With on/off switches
        the filter is time-varying: while off, error changes are skipped, which breaks the
        telescoping of the changes that keeps the LTI peak low, so the bound becomes
        1 + 2 gc / (1 - a) (every change at most 2 max|e|): 3.59 against 2.84 at 80 Hz.
        """
        j = self._joint(joint)
        a = self._a[j]
        gc = self._gc[j]
        if switching:
            return 1.0 + 2.0 * gc / (1.0 - a)
        # h[0] = 1 + gc, h[n>=1] = gc a^(n-1) (a - 1)  (a is never negative, see configure).
        return 1.0 + gc + gc * (1.0 - a) / (1.0 - a)

    def enable(self, joint: int, on: bool) -> None:
        """Switch the lead on or off at run time; takes effect at the next ``step``, bumplessly."""
        self._enabled[self._joint(joint)] = bool(on)

    def enabled(self, joint: int) -> bool:
        return self._enabled[self._joint(joint)]

    def reset(self, joint: int) -> None:
        """Forget the joint's history (the next error is taken as if it had always been)."""
        j = self._joint(joint)
        self._d[j] = 0.0
        self._prev[j] = 0.0
        self._primed[j] = False

    def step(self, joint: int, error: float) -> float:
        """Compensated error for this period. Real-time; ValueError on NaN/inf/huge input."""
        lim = self._max_abs
        if not -lim <= error <= lim:  # also False for NaN
            raise ValueError(f"joint {joint}: lead input {error!r} is not a finite error within ±{lim:g}")
        d = self._d[joint]
        if self._enabled[joint] and self._primed[joint]:
            d = self._a[joint] * d + self._gc[joint] * (error - self._prev[joint])
        elif d != 0.0:
            # Off (or first sample): no error change enters; what is left decays with the
            # filter's own pole -- exactly what the enabled filter does for a held error.
            d = self._a[joint] * d
        if -_SNAP < d < _SNAP:
            d = 0.0
        self._d[joint] = d
        self._prev[joint] = error
        self._primed[joint] = True
        return error + d if d != 0.0 else error


class LoadFeedback(_PerJoint):
    """Per-joint positive load feedback G_f * k * (F . d), force low-passed; off by default.

    ``configure`` sets direction and lever (not real-time); ``set_gain`` sets G_f in [0, 1]
    (run time); ``step(joint, fx, fy, fz)`` is the real-time call.
    """

    __slots__ = (
        "_alpha",
        "_dx",
        "_dy",
        "_dz",
        "_gain",
        "_joints",
        "_lever",
        "_lp",
        "_max_abs",
        "_primed",
        "_slew",
        "_target",
        "period_s",
        "tau_s",
    )

    def __init__(
        self,
        update_hz: float,
        joints: int = DEFAULT_JOINTS,
        tau_s: float = DEFAULT_FORCE_TAU_S,
        gain_slew_per_s: float = math.inf,
        max_abs_input: float = MAX_ABS_INPUT,
    ) -> None:
        self.period_s = 1.0 / _check_rate(update_hz)
        self._joints = _check_joints(joints)
        self._max_abs = float(max_abs_input)
        self.tau_s = 0.0
        self._alpha = 1.0
        self.set_time_constant(tau_s)
        slew = float(gain_slew_per_s)
        if not slew > 0.0:  # inf allowed: no slew
            raise ValueError(f"gain_slew_per_s must be > 0 (inf: none), got {gain_slew_per_s!r}")
        self._slew = slew * self.period_s  # max gain change per step
        n = self._joints
        self._dx = [0.0] * n  # unit direction, leg frame
        self._dy = [0.0] * n
        self._dz = [1.0] * n
        self._lever = [0.0] * n  # N m per N
        self._gain = [0.0] * n  # G_f in effect
        self._target = [0.0] * n  # G_f commanded
        self._lp = [0.0] * n  # low-passed F . d, N
        self._primed = [False] * n

    def set_time_constant(self, tau_s: float) -> None:
        """Force low-pass time constant in s (0: no filtering). Shared by all joints."""
        tau = float(tau_s)
        if not (math.isfinite(tau) and tau >= 0.0):
            raise ValueError(f"force filter time constant must be finite and >= 0 s, got {tau_s!r}")
        self.tau_s = tau
        # Exact for a sample-and-hold input; stable for any tau.
        self._alpha = 1.0 if tau == 0.0 else -math.expm1(-self.period_s / tau)

    @property
    def alpha(self) -> float:
        return self._alpha

    def configure(self, joint: int, direction: Sequence[float], lever_m: float, gain: float = 0.0) -> None:
        """Direction (any non-zero 3-vector, normalised), lever/scale (N m/N), and G_f.

        Not real-time. The low-pass state is kept, so a new direction blends in smoothly.
        """
        j = self._joint(joint)
        if len(direction) != 3:
            raise ValueError(f"joint {j}: direction must have 3 components, got {len(direction)}")
        x, y, z = (float(c) for c in direction)
        norm = math.sqrt(x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm > 1e-9):
            raise ValueError(f"joint {j}: direction {tuple(direction)!r} must be finite and non-zero")
        lever = float(lever_m)
        if not math.isfinite(lever):
            raise ValueError(f"joint {j}: lever {lever_m!r} must be finite")
        self._dx[j] = x / norm
        self._dy[j] = y / norm
        self._dz[j] = z / norm
        self._lever[j] = lever
        self.set_gain(j, gain)

    def direction(self, joint: int) -> tuple[float, float, float]:
        j = self._joint(joint)
        return self._dx[j], self._dy[j], self._dz[j]

    def set_gain(self, joint: int, gain: float) -> None:
        """Command G_f for joint; 0 <= G_f <= 1, anything else (NaN too) is a ValueError."""
        j = self._joint(joint)
        g = float(gain)
        if not 0.0 <= g <= 1.0:
            raise ValueError(
                f"joint {j}: positive load feedback gain G_f must be within 0..1 (seed 7.1.4), got {gain!r}"
            )
        self._target[j] = g
        if self._slew == math.inf:
            self._gain[j] = g

    def gain(self, joint: int) -> float:
        """G_f in effect (it trails the commanded one while a slew is in progress)."""
        return self._gain[self._joint(joint)]

    def filtered_force(self, joint: int) -> float:
        """The low-passed F . d of the last step, N."""
        return self._lp[self._joint(joint)]

    def reset(self, joint: int) -> None:
        """Forget the filtered force; the next sample seeds the filter (no ramp from 0 N)."""
        j = self._joint(joint)
        self._lp[j] = 0.0
        self._primed[j] = False

    def step(self, joint: int, fx: float, fy: float, fz: float) -> float:
        """Feedback torque contribution for this period. Real-time; ValueError on bad force."""
        lim = self._max_abs
        if not (-lim <= fx <= lim and -lim <= fy <= lim and -lim <= fz <= lim):  # NaN fails too
            raise ValueError(
                f"joint {joint}: foot force ({fx!r}, {fy!r}, {fz!r}) N is not finite within ±{lim:g}"
            )
        f = fx * self._dx[joint] + fy * self._dy[joint] + fz * self._dz[joint]
        if self._primed[joint]:
            lp = self._lp[joint]
            lp += self._alpha * (f - lp)
        else:
            # Seed with the first sample: a leg already loaded must not see a ramp from 0 N.
            lp = f
            self._primed[joint] = True
        self._lp[joint] = lp
        g = self._gain[joint]
        target = self._target[joint]
        if g != target:
            step = self._slew
            g = target if abs(target - g) <= step else (g + step if target > g else g - step)
            self._gain[joint] = g
        if g == 0.0:
            return 0.0  # off: exactly zero, never -0.0 or a rounding residue
        return g * self._lever[joint] * lp


def _median_us(fn: Callable[[], None], calls: int, repeats: int) -> float:
    """Median over `repeats` batches of the per-call cost of `fn()` in µs."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter_ns() - t0) / calls / 1000.0)
    return statistics.median(samples)


def main(calls: int = 20000, repeats: int = 25) -> None:
    hz = 80.0
    lead = LeadCompensator(hz)
    load = LoadFeedback(hz)
    for j in range(lead.joints):
        lead.enable(j, True)
        load.configure(j, (0.0, 0.0, 1.0), 0.05, gain=0.5)
    state = [0.0]

    def lead_call() -> None:
        state[0] += 1e-3
        lead.step(7, state[0])

    def load_call() -> None:
        state[0] += 1e-3
        load.step(7, 1.0, -2.0, 30.0 + state[0])

    def overhead() -> None:
        state[0] += 1e-3

    base = _median_us(overhead, calls, repeats)
    lead_us = _median_us(lead_call, calls, repeats)
    load_us = _median_us(load_call, calls, repeats)
    lead.enable(7, False)
    lead_off_us = _median_us(lead_call, calls, repeats)
    print(f"LeadCompensator.step (on):  median {lead_us - base:.3f} µs per call")
    print(f"LeadCompensator.step (off): median {lead_off_us - base:.3f} µs per call")
    print(f"LoadFeedback.step:          median {load_us - base:.3f} µs per call")
    print(
        f"(loop and closure overhead {base:.3f} µs subtracted; 24 joints of both: "
        f"{24 * (lead_us + load_us - 2 * base):.1f} µs per PWM period)"
    )


if __name__ == "__main__":
    main()
