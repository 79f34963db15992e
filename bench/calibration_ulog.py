"""A PX4 calibration flight's ULog (and what the link carried) as a :class:`calibration_series.Series`.

- Clock: ODOMETRY's ``time_usec`` is PX4's boot clock, the ULog's clock; the line through the earliest
  arrivals of (PX4 time, arrival time) maps this process's clock onto it (PX4 SITL's clock ran 0.65 % slower
  than the wall clock on the development machine, so an offset alone drifts by 0.8 s over the flight).  The
  series' time is the flight's schedule clock (this process's), PX4's samples interpolated at the mapped times.
- Frames: the estimate is EKF2's local frame (``vehicle_local_position``, origin ``ref_lat/ref_lon/ref_alt``);
  SIH's ground truth (``vehicle_local_position_groundtruth``) is about SIH's own origin (``SIH_LOC_*``, the
  vehicle's home on the ground), moved into EKF2's frame by the two origins' difference.
- Body rates: ``vehicle_angular_velocity`` (filtered gyro: what the rate controller and ODOMETRY use) against
  ``vehicle_angular_velocity_groundtruth``, sample by sample (both are logged at the same instants, 8 and 12 ms
  apart): their difference is nearly white, so interpolating either would hide a sixth of its spread; the
  series holds the previous sample at each grid time, and ``rate_pairs`` the samples themselves.
"""
from __future__ import annotations

import math

import numpy as np

import calibration_flight as cf
from calibration_series import DT, DT_RATE, Series

EARTH_RADIUS_M = 6378137.0


def clock_map(odometry: np.ndarray) -> tuple[float, float]:
    """``(c, b)`` with ``arrival = c + b * px4_time`` along the earliest arrivals (rows: t, time_usec, ...)."""
    arrival, px4 = odometry[:, 0], odometry[:, 1] / 1e6
    b, c = np.polyfit(px4, arrival, 1)
    c += float(np.percentile(arrival - (c + b * px4), 1.0))
    return float(c), float(b)


def _ulog(path):
    from pyulog import ULog

    topics = ["vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_angular_velocity",
              "vehicle_angular_velocity_groundtruth", "distance_sensor", "vehicle_attitude_groundtruth"]
    u = ULog(str(path), topics)
    return u, {d.name: d.data for d in u.data_list if d.multi_id == 0}


def series(rec) -> tuple[Series, dict]:
    """The Series of one :class:`px4_fly_calibration.Recording`, and facts about the log (origins, clock)."""
    u, d = _ulog(rec.ulog)
    odo = np.array(rec.odometry)
    c, b = clock_map(odo)
    t = np.arange(0.0, cf.DURATION_S, DT)
    tr = np.arange(0.0, cf.DURATION_S, DT_RATE)

    def px4_us(times):  # this process's flight clock -> PX4 microseconds
        return (times - c) / b * 1e6

    lp, gt = d["vehicle_local_position"], d["vehicle_local_position_groundtruth"]
    i0 = int(np.searchsorted(lp["timestamp"], px4_us(0.0)))
    ref = (float(lp["ref_lat"][i0]), float(lp["ref_lon"][i0]), float(lp["ref_alt"][i0]))
    sih = (float(gt["ref_lat"][-1]), float(gt["ref_lon"][-1]), float(gt["ref_alt"][-1]))
    offset = np.array([math.radians(sih[0] - ref[0]) * EARTH_RADIUS_M,
                       math.radians(sih[1] - ref[1]) * EARTH_RADIUS_M * math.cos(math.radians(ref[0])),
                       -(sih[2] - ref[2])])
    ref_changes = int(np.count_nonzero(np.diff(lp["ref_lat"][i0:]) != 0))

    def at(data, key, times):
        return np.interp(px4_us(times), data["timestamp_sample"].astype(float), data[key])

    est_p = np.stack([at(lp, k, t) for k in "xyz"], axis=1)
    est_v = np.stack([at(lp, "v" + k, t) for k in "xyz"], axis=1)
    true_p = np.stack([at(gt, k, t) for k in "xyz"], axis=1) + offset
    true_v = np.stack([at(gt, "v" + k, t) for k in "xyz"], axis=1)
    av, avt = d["vehicle_angular_velocity"], d["vehicle_angular_velocity_groundtruth"]
    both, ia, ig = np.intersect1d(av["timestamp_sample"], avt["timestamp_sample"], return_indices=True)
    w_est = np.stack([av[f"xyz[{k}]"][ia] for k in range(3)], axis=1)
    w_true = np.stack([avt[f"xyz[{k}]"][ig] for k in range(3)], axis=1)
    t_pairs = both.astype(float) / 1e6 * b + c  # the flight clock of each sample
    held = np.clip(np.searchsorted(t_pairs, tr, side="right") - 1, 0, len(t_pairs) - 1)
    est_w, true_w = w_est[held], w_true[held]
    sent_t = np.array([s[0] for s in rec.sent])
    sent = np.array([s[1] for s in rec.sent])
    idx = np.clip(np.searchsorted(sent_t, t, side="right") - 1, 0, len(sent_t) - 1)
    distance = true_agl = None
    if "distance_sensor" in d:
        ds = d["distance_sensor"]
        distance = np.interp(px4_us(t), ds["timestamp"].astype(float), ds["current_distance"])
        true_agl = -np.interp(px4_us(t), gt["timestamp_sample"].astype(float), gt["z"])
    facts = {"ekf_origin": ref, "sih_origin": sih, "origin_offset_ned_m": offset.tolist(),
             "ekf_origin_changes_in_flight": ref_changes, "clock_rate_px4_per_wall": 1.0 / b,
             "ulog": str(rec.ulog), "ver_sw": u.msg_info_dict.get("ver_sw"),
             "sys_name": u.msg_info_dict.get("sys_name")}
    return Series(t, est_p, est_v, true_p, true_v, sent[idx], tr, est_w, true_w, np.asarray(rec.hover),
                  distance, true_agl, (t_pairs, w_est - w_true)), facts


def parameters(path, names) -> dict:
    """PX4's parameter values at boot, from the ULog."""
    from pyulog import ULog

    u = ULog(str(path), [])
    return {n: u.initial_parameters[n] for n in names if n in u.initial_parameters}
