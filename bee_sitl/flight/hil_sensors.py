"""The sensors PX4 reads in HIL simulation, made from the airframe's true state.

Why a module of its own: ``bee_sitl.flight.px4`` is the protocol (sockets, lockstep, motors);
what a sensor measures, in which unit and frame, is here, each with where it comes from, so a
test can hold every number against a hand derivation. There is no noise and no delay: the
vehicle's own state, plus white noise of the levels PX4's own simulated sensors add (``Noise``),
as PX4's HIL interface (``simulator_mavlink``) takes it.

Noise is not decoration: PX4's sensor voting (``DataValidator``) declares a sensor STALE when
it repeats a value (to 1e-6) a hundred times running, which a noiseless barometer or
magnetometer does in a steady hover. Without it PX4 reports "BARO #0 failed: STALE!".

* accelerometer: the specific force at the CG, body FRD, m/s^2 (``State.specific_force``:
  (0, 0, -9.81) at rest);
* gyroscope: the body rates, FRD, rad/s;
* magnetometer: the Earth's field at the home, gauss, rotated into the body. The field is
  PX4's own world-magnetic-model value there (``magnetic_field.toml``), so EKF2's declination
  makes PX4's north the tunnel's +x and its strength and inclination checks pass;
* barometer: the ICAO standard atmosphere at the CG's altitude above mean sea level (hPa, °C);
* GPS: the CG's latitude and longitude by PX4's own local projection
  (``MapProjection::reproject``, azimuthal equidistant, R = 6371000 m), so that PX4's local
  frame from our fixes is our tunnel frame with no scale error; altitude AMSL; NED velocity.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FIELD_FILE = Path(__file__).resolve().parent / "magnetic_field.toml"

G0 = 9.80665  # m/s^2, standard gravity (ICAO; also the airframe's planet at its surface)
# ICAO standard atmosphere, troposphere (Doc 7488): sea-level pressure and temperature, lapse
# rate, and the specific gas constant of dry air R* / M = 8.31432 / 0.0289644
ISA_P0 = 101325.0  # Pa
ISA_T0 = 288.15  # K
ISA_LAPSE = 0.0065  # K/m
ISA_R = 287.05287  # J/(kg K)
EARTH_RADIUS = 6371000.0  # m, PX4's CONSTANTS_RADIUS_OF_EARTH (lib/geo/geo.h)
GPS_UTC_EPOCH_US = 1_767_225_600_000_000  # 2026-01-01T00:00:00Z: HIL_GPS time at t = 0

# HIL_SENSOR.fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS; PX4 reads these groups)
ACCEL_BITS = 0b111
GYRO_BITS = 0b111 << 3
MAG_BITS = 0b111 << 6
BARO_BITS = (1 << 9) | (1 << 11) | (1 << 12)  # abs_pressure, pressure_alt, temperature


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the white noise on each sample: PX4's own simulated sensors'
    (``simulator_sih`` accel 0.1 m/s^2 and gyro 0.01 rad/s, ``sensor_mag_sim`` 0.02, 0.02,
    0.03 G, ``sensor_baro_sim`` 1 Pa), the levels its estimator is tuned to in SITL."""

    accel: float = 0.1  # m/s^2
    gyro: float = 0.01  # rad/s
    mag: tuple[float, float, float] = (0.02, 0.02, 0.03)  # G
    baro: float = 0.01  # hPa


NOISELESS = Noise(0.0, 0.0, (0.0, 0.0, 0.0), 0.0)


@dataclass(frozen=True)
class MagneticField:
    """The field at one home: declination (deg east), inclination (deg down), strength (G)."""

    name: str
    lat: float
    lon: float
    declination_deg: float
    inclination_deg: float
    strength_gauss: float

    def ned(self) -> np.ndarray:
        """The field as a NED vector, gauss."""
        d, i = math.radians(self.declination_deg), math.radians(self.inclination_deg)
        h = self.strength_gauss * math.cos(i)
        return np.array([h * math.cos(d), h * math.sin(d), self.strength_gauss * math.sin(i)])


def surface_distance(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance, m (haversine on PX4's sphere)."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = (math.sin((p2 - p1) / 2) ** 2
         + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2)
    return 2 * EARTH_RADIUS * math.asin(math.sqrt(min(1.0, a)))


def magnetic_field(home: tuple[float, float, float], path: Path = FIELD_FILE) -> MagneticField:
    """The field listed for ``home`` (lat, lon, alt); ValueError naming the file if none is
    close enough: a field from elsewhere would turn PX4's heading away from the tunnel's."""
    data = tomllib.loads(path.read_text())
    for entry in data.get("home", []):
        if surface_distance(home[0], home[1], entry["lat"], entry["lon"]) \
                <= entry["max_distance_m"]:
            return MagneticField(entry["name"], entry["lat"], entry["lon"],
                                 entry["declination_deg"], entry["inclination_deg"],
                                 entry["strength_gauss"])
    names = ", ".join(f"{e['name']} ({e['lat']}, {e['lon']})" for e in data.get("home", []))
    raise ValueError(f"--home {home[0]},{home[1]}: no magnetic field for it in {path.name} "
                     f"(listed: {names}); add the home with PX4's world-magnetic-model values "
                     "there (the file says how)")


def isa(altitude: float) -> tuple[float, float]:
    """Static pressure (hPa) and temperature (°C) of the standard atmosphere at ``altitude`` m
    above mean sea level: p = p0 (T / T0)^(g0 / (L R)), T = T0 - L h."""
    t = ISA_T0 - ISA_LAPSE * altitude
    return ISA_P0 * (t / ISA_T0) ** (G0 / (ISA_LAPSE * ISA_R)) / 100.0, t - 273.15


def geodetic(home: tuple[float, float, float], ned: np.ndarray) -> tuple[float, float, float]:
    """Latitude, longitude (deg) and altitude (m AMSL) of a NED offset from ``home``, by the
    inverse of PX4's local projection (lib/geo ``MapProjection::reproject``)."""
    lat0, lon0 = math.radians(home[0]), math.radians(home[1])
    x, y = float(ned[0]) / EARTH_RADIUS, float(ned[1]) / EARTH_RADIUS
    c = math.hypot(x, y)
    alt = home[2] - float(ned[2])
    if c == 0.0:
        return home[0], home[1], alt
    sc, cc = math.sin(c), math.cos(c)
    lat = math.asin(cc * math.sin(lat0) + x * sc * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sc, c * math.cos(lat0) * cc - x * math.sin(lat0) * sc)
    return math.degrees(lat), math.degrees(lon), alt


def _i16(x: float) -> int:
    """A signed 16-bit field, rounded and clamped (a crash's spike must not stop the link)."""
    return max(-32768, min(32767, round(x))) if math.isfinite(x) else 0


@dataclass(frozen=True)
class Sensors:
    """One HIL sample's readings, SI and MAVLink units as HIL_SENSOR and HIL_GPS carry them."""

    accel: np.ndarray  # m/s^2, FRD, specific force
    gyro: np.ndarray  # rad/s, FRD
    mag: np.ndarray  # gauss, FRD
    pressure_hpa: float
    temperature_c: float
    altitude: float  # m AMSL (the CG)
    lat: float  # deg
    lon: float  # deg


class HilSensors:
    """The readings of a vehicle state at a home, and the MAVLink messages carrying them."""

    def __init__(self, home: tuple[float, float, float], field: MagneticField | None = None,
                 noise: Noise = Noise(), seed: int = 0) -> None:
        """``seed`` draws the noise: the same seed and the same answers, the same readings."""
        self.home = home
        self.field = field if field is not None else magnetic_field(home)
        self.b_ned = self.field.ned()
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    def read(self, state: Any) -> Sensors:
        """The sensors' readings of ``state`` (a ``vehicle.State``), noise added."""
        lat, lon, alt = geodetic(self.home, state.position)
        p, t = isa(alt)
        n, w = self.noise, self.rng.standard_normal(10)
        return Sensors(np.asarray(state.specific_force, dtype=np.float64) + n.accel * w[0:3],
                       np.asarray(state.body_rates, dtype=np.float64) + n.gyro * w[3:6],
                       state.R_world_from_body.T @ self.b_ned + np.multiply(n.mag, w[6:9]),
                       p + n.baro * float(w[9]), t, alt, lat, lon)

    @staticmethod
    def hil_sensor(mav: Any, s: Sensors, time_usec: int, mag: bool, baro: bool) -> Any:
        """HIL_SENSOR (id 0, the IMU PX4 takes its lockstep clock from): accel and gyro always,
        the magnetometer and barometer groups when ``mag`` / ``baro``."""
        fields = ACCEL_BITS | GYRO_BITS | (MAG_BITS if mag else 0) | (BARO_BITS if baro else 0)
        a, g, m = s.accel, s.gyro, s.mag
        return mav.hil_sensor_encode(
            time_usec, float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]),
            float(g[2]), float(m[0]), float(m[1]), float(m[2]), s.pressure_hpa, 0.0,
            s.altitude, s.temperature_c, fields, 0)

    @staticmethod
    def hil_gps(mav: Any, s: Sensors, velocity: np.ndarray, time_usec: int) -> Any:
        """HIL_GPS: a 3D fix; lat/lon degE7, alt mm, eph/epv cm (PX4 reads them as cm),
        velocities cm/s, course over ground cdeg (65535 when standing)."""
        vn, ve, vd = (float(v) for v in velocity)
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if speed > 0.05 else 65535
        return mav.hil_gps_encode(
            GPS_UTC_EPOCH_US + time_usec, 3, round(s.lat * 1e7), round(s.lon * 1e7),
            round(s.altitude * 1000), 30, 40, min(65535, round(speed * 100)), _i16(vn * 100),
            _i16(ve * 100), _i16(vd * 100), cog, 10, 0, 0)

    @staticmethod
    def hil_state(mav: Any, state: Any, s: Sensors, air_velocity: np.ndarray,
                  time_usec: int) -> Any:
        """HIL_STATE_QUATERNION, the ground truth PX4 logs beside its estimate: attitude,
        body rates, position, NED velocity (cm/s), airspeed (cm/s, through the air:
        ``air_velocity`` is the wind's) and acceleration (mG, MAVLink's unit)."""
        q = [float(v) for v in state.quaternion]
        v, acc = state.velocity, state.acceleration
        airspeed = min(65535, round(float(np.linalg.norm(v - air_velocity)) * 100))
        return mav.hil_state_quaternion_encode(
            time_usec, q, float(state.body_rates[0]), float(state.body_rates[1]),
            float(state.body_rates[2]), round(s.lat * 1e7), round(s.lon * 1e7),
            round(s.altitude * 1000), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100),
            airspeed, airspeed, _i16(acc[0] / G0 * 1000), _i16(acc[1] / G0 * 1000),
            _i16(acc[2] / G0 * 1000))
