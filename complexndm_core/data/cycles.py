"""The bench's drive cycles and boundary temperatures: operating points held and ramped in styles,
the operating rule that protects the motor, the coolant and ambient traces and a profile's initial
state (``docs/pmsm_bench.md``, "Drive cycles and boundary temperatures", (E15), (E16), (E19))."""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from complexndm_core.data.bench_params import (
    COOLANT_KINDS,
    PM,
    SAMPLE_PERIOD_S,
    STYLE_NAMES,
    WINDING,
    BenchParams,
)
from complexndm_core.data.machine import envelope_table, operating_point, torque_envelope
from complexndm_core.data.thermal import operating_steady_state

class CycleStyle(NamedTuple):
    """How a stretch of a drive session looks."""
    hold_scale: float        # multiplies the random hold durations, 1
    load: float              # mean share of the torque envelope of a working point, 1
    p_idle: float            # chance that the next point is an idle phase (0 rpm, 0 Nm), 1
    p_brake: float           # chance that a working point brakes (negative torque), 1


STYLES = {                   # (E19) in the order of bench_params.STYLE_NAMES
    "steady": CycleStyle(hold_scale=1.0, load=0.45, p_idle=0.12, p_brake=0.2),
    "dynamic": CycleStyle(hold_scale=0.25, load=0.45, p_idle=0.08, p_brake=0.3),
    "heavy": CycleStyle(hold_scale=0.6, load=0.65, p_idle=0.06, p_brake=0.2),
    "light": CycleStyle(hold_scale=1.5, load=0.20, p_idle=0.25, p_brake=0.15),
}


def drive_cycle(rng: np.random.Generator, stretches, t_coolant, t_ambient, params: BenchParams,
                dt: float = SAMPLE_PERIOD_S, table=None):
    """Bench set points ``(speed_rpm, torque_cmd)``, each ``(N,)``, ``N = sum`` of the stretch lengths.

    ``stretches`` is a list of ``(CycleStyle, n_samples)``; ``t_coolant``, ``t_ambient`` are the
    boundary traces ``(N,)`` in degC. Operating points are held for log-uniform random durations and
    ramped linearly between them (speed and torque ramp rates drawn per change), with idle phases.
    A point whose steady state (at the coolant of that moment) would take the winding above
    ``rating_winding`` or the magnet above ``rating_pm`` is an overload point: it is held at most
    ``overload_hold_max_s`` and followed by a cool-down point (idle or light load), as a bench
    operator protects the motor. The torque is finally clipped to the envelope at the actual speed.
    """
    table = envelope_table(params) if table is None else table
    ends = np.cumsum([n for _, n in stretches]) * dt
    n_samples = int(round(ends[-1] / dt))
    t_knots, n_knots, tq_knots = [0.0], [0.0], [0.0]
    log_hold = np.log([params.hold_min_s, params.hold_max_s])
    cool_down = False
    while t_knots[-1] < ends[-1]:
        now = min(int(t_knots[-1] / dt), n_samples - 1)
        style = stretches[int(np.searchsorted(ends, t_knots[-1], side="right"))][0]
        hold = style.hold_scale * math.exp(rng.uniform(*log_hold))
        if rng.random() < style.p_idle or (cool_down and rng.random() < 0.5):
            speed, torque, hold = 0.0, 0.0, rng.uniform(60.0, 900.0)
            cool_down = False
        else:
            speed = params.n_max * rng.beta(1.3, 1.3) if rng.random() > 0.05 else 0.0
            load = min(style.load, 0.15) if cool_down else style.load
            share = rng.beta(2.0, 2.0 * (1.0 - load) / load)
            limit = float(torque_envelope(speed, params, table))
            sign = -1.0 if rng.random() < style.p_brake else 1.0
            torque = sign * share * (limit if sign > 0 else min(limit, -params.t_min))
            hot = operating_steady_state(*operating_point(torque, speed, params), speed,
                                         t_coolant[now], t_ambient[now], params)
            cool_down = bool(hot[WINDING] > params.rating_winding or hot[PM] > params.rating_pm)
            if cool_down:
                hold = min(hold, rng.uniform(10.0, params.overload_hold_max_s))
        ramp = max(abs(speed - n_knots[-1]) / rng.uniform(*params.speed_ramp),
                   abs(torque - tq_knots[-1]) / rng.uniform(*params.torque_ramp), 1.0)
        t_knots += [t_knots[-1] + ramp, t_knots[-1] + ramp + hold]
        n_knots += [speed, speed]
        tq_knots += [torque, torque]
    t = np.arange(n_samples) * dt
    speed = np.interp(t, t_knots, n_knots)
    torque = np.interp(t, t_knots, tq_knots)
    limit = 0.98 * torque_envelope(speed, params, table)
    return speed, np.clip(torque, -np.minimum(limit, -params.t_min), limit)


def coolant_trace(rng: np.random.Generator, n_samples: int, params: BenchParams,
                  dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """(E15) Coolant temperature, degC, ``(n_samples,)``, of one of :data:`COOLANT_KINDS`, drawn
    with the chances ``params.coolant_kinds`` (no draw when one kind has them all, as on the bench):

    * ``stepped``: random set points held ``coolant_hold_min`` (15-90 min), tracked by the bench's
      coolant controller as a first-order lag (``coolant_tau_s``);
    * ``constant``: one set point for the whole profile;
    * ``varying``: one set point plus a slow swing of three sinusoids (periods 30 min to 2 h) of
      peak at most ``coolant_swing_K``.

    Every kind has a slow drift of peak at most ``coolant_drift_K`` on top (periods 20-90 min)."""
    kind = _pick(rng, params.coolant_kinds)
    t = np.arange(n_samples) * dt
    if COOLANT_KINDS[kind] == "stepped":
        switches, targets = [0], [rng.uniform(*params.coolant_range)]
        while switches[-1] < n_samples:
            switches.append(switches[-1] + int(60.0 * rng.uniform(*params.coolant_hold_min) / dt))
            targets.append(rng.uniform(*params.coolant_range))
        base = coolant_response(switches[:-1], targets[:-1], n_samples, params, dt)
    else:
        base = np.full(n_samples, rng.uniform(*params.coolant_range))
        if COOLANT_KINDS[kind] == "varying":
            base = base + _slow_drift(rng, t, amplitude=params.coolant_swing_K, periods_s=(1800.0, 7200.0))
    return base + _slow_drift(rng, t, amplitude=params.coolant_drift_K, periods_s=(1200.0, 5400.0))


def _pick(rng: np.random.Generator, chances) -> int:
    """An index drawn with the relative ``chances``: the only nonzero one without a draw, a uniform
    integer when all are equal (as ``rng.integers``), else ``rng.choice``."""
    chances = np.asarray(chances, dtype=float)
    nonzero = np.flatnonzero(chances > 0)
    if len(nonzero) == 1:
        return int(nonzero[0])
    if np.all(chances == chances[0]):
        return int(rng.integers(len(chances)))
    return int(rng.choice(len(chances), p=chances / chances.sum()))


def coolant_response(switches, targets, n_samples: int, params: BenchParams,
                     dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """Coolant temperature under piecewise-constant set points, degC, ``(n_samples,)``: set point
    ``targets[j]`` from sample ``switches[j]`` on (``switches[0] == 0``, where the coolant starts at
    ``targets[0]``), reached by a first-order lag with time constant ``coolant_tau_s``."""
    out = np.empty(n_samples)
    value = targets[0]
    bounds = list(switches) + [n_samples]
    for start, stop, target in zip(bounds[:-1], bounds[1:], targets):
        tau = np.arange(stop - start) * dt
        out[start:stop] = target + (value - target) * np.exp(-tau / params.coolant_tau_s)
        value = target + (value - target) * math.exp(-(stop - start) * dt / params.coolant_tau_s)
    return out


def ambient_trace(rng: np.random.Generator, n_samples: int, params: BenchParams,
                  dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """(E16) Ambient temperature of the bench room, degC, ``(n_samples,)``: a base value drawn from
    ``ambient_range`` plus a slow drift of peak at most ``ambient_drift_K`` (periods 40 min to 4 h)."""
    t = np.arange(n_samples) * dt
    return rng.uniform(*params.ambient_range) + _slow_drift(rng, t, amplitude=params.ambient_drift_K,
                                                            periods_s=(2400.0, 14400.0))


def _slow_drift(rng: np.random.Generator, t: np.ndarray, amplitude: float, periods_s) -> np.ndarray:
    """Sum of three slow sinusoids with random periods and phases, peak <= ``amplitude``."""
    periods = rng.uniform(*periods_s, size=3)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=3)
    weights = rng.dirichlet(np.ones(3)) * amplitude
    return (weights * np.sin(2.0 * math.pi * t[:, None] / periods + phases)).sum(axis=1)


def initial_state(rng: np.random.Generator, t_coolant: float, t_ambient: float,
                  params: BenchParams, table=None) -> np.ndarray:
    """Node temperatures at the start of a profile, degC, ``(4,)``: a cold start near the coolant
    (rotor between coolant and ambient) or a warm restart partway to a random load's steady state."""
    if rng.random() < 0.5:
        cold = np.full(4, t_coolant) + rng.normal(0.0, 0.5, 4)
        cold[PM] = t_coolant + rng.uniform(0.2, 0.6) * (t_ambient - t_coolant)
        return cold
    speed = rng.uniform(500.0, 4000.0)
    torque = rng.uniform(0.2, 0.5) * float(torque_envelope(speed, params, table))
    hot = operating_steady_state(*operating_point(torque, speed, params), speed, t_coolant, t_ambient, params)
    return t_coolant + rng.uniform(0.2, 0.8) * (hot - t_coolant)



def profile_styles(pid: int, rng: np.random.Generator, n_samples: int,
                   params: BenchParams) -> list[tuple[CycleStyle, int]]:
    """(E19) Styles of the stretches of a profile, each drawn with the chances ``params.style_weights``.
    Profile 65 (plotted) is scripted rich: a demanding first half, then two hours of light load over
    which the motor cools evenly, then a dynamic end."""
    if pid == 65:
        fractions = (("dynamic", 0.25), ("heavy", 0.2), ("light", 0.45))
        head = [(STYLES[name], int(f * n_samples)) for name, f in fractions]
        return head + [(STYLES["dynamic"], n_samples - sum(n for _, n in head))]
    stretches, left = [], n_samples
    while left > 0:
        take = min(left, int(rng.uniform(0.3, 1.0) * n_samples))
        stretches.append((STYLES[STYLE_NAMES[_pick(rng, params.style_weights)]], take))
        left -= take
    return stretches

