#!/usr/bin/env python3
"""A stand-in PX4 SITL for quadstack's laws flying PX4 on the built-in plant (`px4_sim --law`),
written with pymavlink, independent of the Rust code.

It is both of PX4's links at once:
- the HIL client on TCP (as PX4 SITL with airframe 10016): each HIL_SENSOR answered with
  HIL_ACTUATOR_CONTROLS (lockstep), its clock the sensors' time_usec;
- the autopilot on the offboard UDP link (system 1, component 1): heartbeats, COMMAND_ACKs,
  the streams SET_MESSAGE_INTERVAL asks for (ODOMETRY from the simulator's ground truth,
  EXTENDED_SYS_STATE, HIGHRES_IMU) on its clock, offboard only on a running setpoint stream,
  arming, AUTO.LAND on MAV_CMD_NAV_LAND (a vertical-speed hold, disarmed on the ground).

On the attitude interface (SET_ATTITUDE_TARGET with the body rates ignored) its attitude loop
is PX4's: the rate setpoint 2 K sign(w) (x, y, z) of the error quaternion q^-1 q_sp, K = 6.5
(MC_ROLL_P's default), into the same rate loop.

Its rate loop is a known one: the body-rate setpoint of SET_ATTITUDE_TARGET held --delay s,
then followed with a first-order time constant --tau s (the wanted angular acceleration
(w_sp - w)/tau, times the inertia, is the torque); thrust through PX4's linear map (each
motor's output is the normalised thrust, the torque split by PX4's quad-X geometry around it;
output u turns a rotor at w_idle + u (w_max - w_idle)). So the plant's motors add their own
lag to the loop the laws see, as on PX4.

Everything it saw goes to --report as JSON when it exits (the server closing the TCP link).
"""
import argparse
import collections
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from hil_client import connect as connect_hil  # noqa: E402

G = 9.80665
OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
R_EARTH = 6371000.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hil-port", type=int, required=True)
    ap.add_argument("--offboard-port", type=int, required=True)
    ap.add_argument("--report", required=True)
    ap.add_argument("--delay", type=float, default=0.03, help="rate loop dead time [s]")
    ap.add_argument("--tau", type=float, default=0.04, help="rate loop time constant [s]")
    # The Iris of configs/vehicles/iris.toml and px4_sim's motor map.
    ap.add_argument("--mass", type=float, default=1.535)
    ap.add_argument("--inertia", default="0.029125,0.029125,0.055225")
    ap.add_argument("--arm", type=float, default=0.25)
    ap.add_argument("--ct", type=float, default=5.84e-6)
    ap.add_argument("--km", type=float, default=0.06)
    ap.add_argument("--omega-max", type=float, default=1100.0)
    ap.add_argument("--omega-idle", type=float, default=100.0)
    ap.add_argument("--wall-timeout", type=float, default=120.0)
    a = ap.parse_args()
    J = [float(x) for x in a.inertia.split(",")]
    d = a.arm / math.sqrt(2.0)

    hil = connect_hil(a.hil_port, timeout=30.0)
    ob = mavutil.mavlink_connection("udpout:127.0.0.1:%d" % a.offboard_port, source_system=1,
                                    source_component=1, dialect="common")
    rep = {
        "sensors": 0, "setpoints": 0, "setpoints_flying": 0, "type_masks": [], "thrust_min": None, "thrust_max": None,
        "intervals": {}, "offboard_at": None, "armed_at": None, "land_at": None,
        "disarmed_at": None, "odometry_sent": 0, "hover_u": [], "modes": [],
    }
    armed = False
    mode = LOITER
    stream_since = None
    last_sp = None
    sp_queue = collections.deque()  # (t, (wx, wy, wz) or None, u, q_sp or None)
    w_sp = (0.0, 0.0, 0.0)
    q_sp = None
    u_sp = 0.0
    intervals = {}
    next_send = {}
    next_hb = 0.0
    origin = None
    state = None  # (t, p, v, q, w)
    accel = (0.0, 0.0, -G)
    gyro = (0.0, 0.0, 0.0)
    wall_end = time.time() + a.wall_timeout

    def heartbeat():
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ARMED if armed else 0)
        ob.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, mode,
                              mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY)

    def omega_of(u):
        return a.omega_idle + max(0.0, min(1.0, u)) * (a.omega_max - a.omega_idle)

    def outputs(u, torque):
        """PX4's quad-X around the collective output u: the rotor thrusts that give
        torque, each turned into its output."""
        t_each = a.ct * omega_of(u) ** 2
        tx, ty, tz = torque
        # Inverse of [T; tx; ty; tz] = M [T1..T4] (vehicle/src/mixer.rs, PX4's order).
        dT = [(-tx / d + ty / d + tz / a.km) / 4.0,
              (tx / d - ty / d + tz / a.km) / 4.0,
              (tx / d + ty / d - tz / a.km) / 4.0,
              (-tx / d - ty / d - tz / a.km) / 4.0]
        out = []
        for i in range(4):
            ti = max(t_each + dT[i], 0.0)
            wi = math.sqrt(ti / a.ct)
            out.append(max(0.0, min(1.0, (wi - a.omega_idle) / (a.omega_max - a.omega_idle))))
        return out

    last_flying_sp = None
    while time.time() < wall_end:
        # The offboard link: everything pending.
        while True:
            m = ob.recv_match(blocking=False)
            if m is None:
                break
            typ = m.get_type()
            if typ == "BAD_DATA":
                continue
            t_now = state[0] if state else 0.0
            if typ == "SET_ATTITUDE_TARGET":
                rep["setpoints"] += 1
                if m.type_mask not in rep["type_masks"]:
                    rep["type_masks"].append(m.type_mask)
                last_sp = t_now
                if stream_since is None:
                    stream_since = t_now
                if mode == OFFBOARD and armed:
                    rep["setpoints_flying"] += 1
                    # The longest the stream went without a setpoint while PX4 flew it (PX4
                    # leaves offboard after COM_OF_LOSS_T, 1 s by default).
                    if last_flying_sp is not None:
                        rep["setpoint_max_gap_s"] = max(rep.get("setpoint_max_gap_s", 0.0),
                                                        t_now - last_flying_sp)
                    last_flying_sp = t_now
                    th = float(m.thrust)
                    rep["thrust_min"] = th if rep["thrust_min"] is None else min(rep["thrust_min"], th)
                    rep["thrust_max"] = th if rep["thrust_max"] is None else max(rep["thrust_max"], th)
                    if m.type_mask & 7 == 7:
                        rep["attitude_setpoints_flying"] = rep.get("attitude_setpoints_flying", 0) + 1
                        sp_queue.append((t_now, None, th, tuple(m.q)))
                    else:
                        if rep.get("attitude_setpoints_flying"):
                            # A rate setpoint once the attitude ones flow (the bridge's own
                            # idle stream comes before, until it sees the flight start).
                            rep["rates_after_attitude"] = rep.get("rates_after_attitude", 0) + 1
                        sp_queue.append((t_now, (m.body_roll_rate, m.body_pitch_rate,
                                                 m.body_yaw_rate), th, None))
            elif typ == "COMMAND_LONG":
                c = m.command
                if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    mid, us = int(m.param1), m.param2
                    intervals[mid] = 1e6 / us if us > 0 else 0.0
                    rep["intervals"][str(mid)] = intervals[mid]
                    ob.mav.command_ack_send(c, mav.MAV_RESULT_ACCEPTED)
                elif c == mav.MAV_CMD_DO_SET_MODE:
                    streamed = 0.0 if stream_since is None else t_now - stream_since
                    if int(m.param2) == 6 and not (
                            last_sp is not None and t_now - last_sp < 0.5 and streamed > 0.5):
                        ob.mav.command_ack_send(c, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                    elif int(m.param2) in (4, 6):
                        mode = OFFBOARD if int(m.param2) == 6 else (
                            LAND if int(m.param3) == 6 else LOITER)
                        rep["modes"].append({OFFBOARD: "offboard", LAND: "land"}.get(mode, "loiter"))
                        if mode == OFFBOARD:
                            rep["offboard_at"] = t_now
                        ob.mav.command_ack_send(c, mav.MAV_RESULT_ACCEPTED)
                        next_hb = t_now
                    else:
                        ob.mav.command_ack_send(c, mav.MAV_RESULT_UNSUPPORTED)
                elif c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    armed = m.param1 == 1.0
                    if armed:
                        rep["armed_at"] = t_now
                    ob.mav.command_ack_send(c, mav.MAV_RESULT_ACCEPTED)
                    next_hb = t_now
                elif c == mav.MAV_CMD_NAV_LAND:
                    mode = LAND
                    rep["land_at"] = t_now
                    rep["modes"].append("land")
                    ob.mav.command_ack_send(c, mav.MAV_RESULT_ACCEPTED)
                    next_hb = t_now
                else:
                    ob.mav.command_ack_send(c, mav.MAV_RESULT_UNSUPPORTED)

        # The HIL link: the next message (the server's lockstep waits for our answer).
        try:
            msg = hil.recv_match(type=["HIL_SENSOR", "HIL_STATE_QUATERNION", "HIL_GPS"],
                                 blocking=True, timeout=0.05)
        except OSError:
            break
        if msg is None:
            if hil.closed or getattr(hil, "port", None) is None:
                break
            continue
        typ = msg.get_type()
        if typ == "HIL_STATE_QUATERNION":
            if origin is None:
                origin = (msg.lat, msg.lon, msg.alt)
            lat0 = origin[0] * 1e-7 * math.pi / 180.0
            n = (msg.lat - origin[0]) * 1e-7 * math.pi / 180.0 * R_EARTH
            e = (msg.lon - origin[1]) * 1e-7 * math.pi / 180.0 * R_EARTH * math.cos(lat0)
            p = (n, e, -(msg.alt - origin[2]) / 1000.0)
            v = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
            q = tuple(msg.attitude_quaternion)
            state = (msg.time_usec * 1e-6, p, v, q,
                     (msg.rollspeed, msg.pitchspeed, msg.yawspeed))
            continue
        if typ != "HIL_SENSOR":
            continue
        rep["sensors"] += 1
        t = msg.time_usec * 1e-6
        accel = (msg.xacc, msg.yacc, msg.zacc)
        gyro = (msg.xgyro, msg.ygyro, msg.zgyro)

        # Control.
        while sp_queue and sp_queue[0][0] <= t - a.delay:
            _, w_new, u_sp, q_sp = sp_queue.popleft()
            if w_new is not None:
                w_sp = w_new
        if armed and mode == OFFBOARD and last_sp is not None and t - last_sp > 1.0:
            mode = LOITER  # PX4's offboard-loss failsafe
            rep["modes"].append("failsafe loiter")
        controls = [0.0, 0.0, 0.0, 0.0]
        if armed and state is not None:
            if mode == OFFBOARD and q_sp is not None:
                # PX4's attitude loop: the error quaternion q^-1 q_sp, rates 2 K sign(w) v.
                w0, x0, y0, z0 = state[3]
                w1, x1, y1, z1 = q_sp
                ew = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
                ev = (w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1,
                      w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1,
                      w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1)
                sgn = 1.0 if ew >= 0 else -1.0
                wd, u = tuple(2.0 * 6.5 * sgn * c for c in ev), u_sp
            elif mode == OFFBOARD:
                wd, u = w_sp, u_sp
            else:
                # LOITER / LAND: level, and a vertical speed (0 or 0.7 m/s down).
                qw, qx, qy, qz = state[3]
                roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
                pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
                wd = (-4.0 * roll, -4.0 * pitch, 0.0)
                vz_want = 0.7 if mode == LAND else 0.0
                u_h = (math.sqrt(a.mass * G / (4 * a.ct)) - a.omega_idle) / (a.omega_max - a.omega_idle)
                u = u_h * (1.0 + 0.3 * (state[2][2] - vz_want))
            torque = tuple(J[i] * (wd[i] - gyro[i]) / a.tau for i in range(3))
            controls = outputs(u, torque)
            if mode == OFFBOARD and abs(state[2][2]) < 0.05 and -state[1][2] > 1.0:
                rep["hover_u"].append(u)
            if mode == LAND and -state[1][2] < 0.05 and abs(state[2][2]) < 0.2:
                armed = False
                rep["disarmed_at"] = t
                next_hb = t
        controls += [0.0] * 12
        hil.mav.hil_actuator_controls_send(msg.time_usec, controls, ARMED if armed else 0, 0)

        # The offboard link's streams, on the simulator's clock.
        if t >= next_hb:
            next_hb = t + 1.0
            heartbeat()
        for mid, hz in intervals.items():
            if hz <= 0 or t < next_send.get(mid, 0.0):
                continue
            next_send[mid] = max(next_send.get(mid, 0.0) + 1.0 / hz, t)
            if mid == 331 and state is not None:
                ts, p, v, q, _ = state
                # The estimate extrapolated to now by its velocity; rates from the gyro.
                pe = [p[i] + v[i] * (t - ts) for i in range(3)]
                cov = [float("nan")] + [0.0] * 20
                ob.mav.odometry_send(msg.time_usec, mav.MAV_FRAME_LOCAL_NED,
                                     mav.MAV_FRAME_LOCAL_NED, pe[0], pe[1], pe[2], list(q),
                                     v[0], v[1], v[2], gyro[0], gyro[1], gyro[2], cov, cov, 0)
                rep["odometry_sent"] += 1
            elif mid == 245:
                airborne = state is not None and -state[1][2] > 0.05
                landed = (mav.MAV_LANDED_STATE_IN_AIR if armed and airborne
                          else mav.MAV_LANDED_STATE_ON_GROUND)
                ob.mav.extended_sys_state_send(mav.MAV_VTOL_STATE_UNDEFINED, landed)
            elif mid == 105:
                ob.mav.highres_imu_send(msg.time_usec, accel[0], accel[1], accel[2],
                                        gyro[0], gyro[1], gyro[2], 0, 0, 0, 1013.0, 0, 0,
                                        20.0, 0)

    rep["armed_final"] = armed
    with open(a.report, "w") as f:
        json.dump(rep, f)


if __name__ == "__main__":
    sys.exit(main())
