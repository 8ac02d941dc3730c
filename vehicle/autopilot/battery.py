"""A 3S LiPo pack for the quad450, so a ground station has a battery to show and watch drain.

ArduPilot's SITL simulates a pack and its battery monitor (``BATT_MONITOR 4``: voltage and
current) measures it; here the same split: :class:`Battery` is the pack, read through the
monitor's ArduCopter parameters (``BATT_MONITOR``, ``BATT_CAPACITY``). The model, simple on
purpose so a test can work its numbers by hand:

* current I = I_AVIONICS + I_MOTOR_MAX * sum(c_i ** 1.5) over the four ESC commands c_i in
  [0, 1]. Thrust is c * T_max in steady state (``vehicle.airframe``), and a rotor's power
  goes as thrust ** 1.5 (momentum theory), so at a near-constant pack voltage its current
  does too. Hovering (c = MOT_THST_HOVER = 0.375 on every motor) draws
  0.5 + 4 * 12 * 0.375 ** 1.5 = 11.52 A, about 130 W for the 1 kg quad;
* consumed charge and energy integrate I and V * I over simulated time;
* the resting (open-circuit) voltage follows the state of charge along a LiPo discharge curve,
  and the pack sags under load by I * R_INTERNAL.

The pack does not limit the motors: an empty pack reads 0 % and a low voltage, and the vehicle
flies on (no battery failsafe here; docs/autopilot.md).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

CELLS = 3
I_AVIONICS = 0.5  # A: flight controller, receiver, ESCs at rest
I_MOTOR_MAX = 12.0  # A per motor at full command (a 2212 motor on 10" props, 3S)
R_INTERNAL = 0.03  # ohm: pack plus wiring
# Resting voltage per cell against state of charge (%), a typical LiPo discharge curve.
CELL_CURVE = ((0.0, 3.00), (5.0, 3.10), (20.0, 3.40), (50.0, 3.75), (80.0, 3.99),
              (100.0, 4.20))
MIN_CAPACITY_MAH = 10  # ArduPilot: a BATT_CAPACITY at or below this has no remaining %


@dataclass(frozen=True, slots=True)
class Reading:
    """What the battery monitor reports at one instant."""

    voltage: float  # V, under load
    current: float  # A
    consumed_mah: float
    consumed_wh: float
    remaining_pct: int  # 0..100, -1 when unknown (no usable BATT_CAPACITY)


def cell_voltage(soc_pct: float) -> float:
    """Resting cell voltage at a state of charge (%), linear between CELL_CURVE's points."""
    soc = min(max(soc_pct, 0.0), 100.0)
    for (s0, v0), (s1, v1) in itertools.pairwise(CELL_CURVE):
        if soc <= s1:
            return v0 + (soc - s0) / (s1 - s0) * (v1 - v0)
    return CELL_CURVE[-1][1]


def current(motor_commands: Sequence[float]) -> float:
    """Pack current, A, for the four ESC commands (module docstring)."""
    return I_AVIONICS + I_MOTOR_MAX * sum(max(0.0, min(1.0, c)) ** 1.5 for c in motor_commands)


class Battery:
    """The pack, full at the start; ``params`` is the autopilot's live parameter values
    (BATT_MONITOR, BATT_CAPACITY are read at each use, so a write acts at once)."""

    def __init__(self, params: Mapping[str, float]) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        """A fresh pack (a new flight: ``Autopilot.reset``)."""
        self.consumed_mah = 0.0
        self.consumed_wh = 0.0
        self.current = I_AVIONICS
        self.voltage = self._resting()

    @property
    def capacity_mah(self) -> float:
        """The pack's capacity: what BATT_CAPACITY says it is."""
        return float(self.params.get("BATT_CAPACITY", 0.0))

    @property
    def monitored(self) -> bool:
        """BATT_MONITOR != 0: a monitor is configured (SYS_STATUS and BATTERY_STATUS show it)."""
        return self.params.get("BATT_MONITOR", 0) != 0

    def _soc_pct(self) -> float:
        capacity = self.capacity_mah
        if capacity <= 0.0:
            return 100.0  # no capacity given: the pack never empties
        return 100.0 * (capacity - self.consumed_mah) / capacity

    def _resting(self) -> float:
        return CELLS * cell_voltage(self._soc_pct())

    def advance(self, motor_commands: Sequence[float], dt: float) -> None:
        """Draw the current these motor commands take for ``dt`` s of simulated time."""
        self.current = current(motor_commands)
        self.voltage = max(0.0, self._resting() - self.current * R_INTERNAL)
        self.consumed_mah += self.current * dt / 3.6
        self.consumed_wh += self.voltage * self.current * dt / 3600.0

    def reading(self) -> Reading:
        """The monitor's view: ArduPilot's remaining % = 100 (capacity - consumed) / capacity,
        clamped to 0..100 and truncated; -1 without a usable capacity."""
        capacity = self.capacity_mah
        if capacity <= MIN_CAPACITY_MAH:
            remaining = -1
        else:
            remaining = int(min(max(100.0 * (capacity - self.consumed_mah) / capacity, 0.0),
                                100.0))
        return Reading(self.voltage, self.current, self.consumed_mah, self.consumed_wh,
                       remaining)
