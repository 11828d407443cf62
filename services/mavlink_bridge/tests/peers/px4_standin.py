#!/usr/bin/env python3
"""A stand-in PX4 for the MAVLink bridge's tests, written with pymavlink (PyPI), independent of
the Rust code: it speaks like PX4 on its offboard link and checks what the bridge sends.

It is an autopilot (system 1, component 1) with a simple vehicle: PX4's rate loop as a first-order
lag (tau 50 ms) on the commanded body rates (on the attitude interface, body rates ignored, PX4's
attitude loop before it: 2 K sign(w) v of the error quaternion, K = 6.5), thrust along -z body with PX4's linear thrust
model (normalised thrust u holds hover at --hover-thrust), linear drag, a ground at z = 0.
It follows PX4's offboard rules: heartbeats (MAVLink 1 until it hears MAVLink 2, as PX4 on a
serial link), streams only what SET_MESSAGE_INTERVAL asked for, offboard accepted only with a
setpoint stream running, arming refused on request (--refuse-arm) with PX4's STATUSTEXT,
offboard-loss failsafe after 1 s without setpoints (COM_OF_LOSS_T) to hold, AUTO.LAND on
MAV_CMD_NAV_LAND and disarm on the ground. It also sends what a real link carries: frames
of a message id the common dialect does not know, a frame with a bad checksum, a heartbeat of
another system.

Everything it saw goes to --report as JSON when it exits.
"""
import argparse
import json
import math
import random
import os
import signal
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

G = 9.80665
OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def rot(q):
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True, help="udpout:HOST:PORT or a serial device")
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--report", required=True)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--hover-thrust", type=float, default=0.5)
    ap.add_argument("--refuse-arm", action="store_true")
    ap.add_argument("--silent-at", type=float, default=None,
                    help="seconds after arming: stop sending anything (link loss)")
    ap.add_argument("--silent-for", type=float, default=1.5)
    ap.add_argument("--no-ack", action="store_true", help="never answer a command")
    ap.add_argument("--flood-at", type=float, default=None,
                    help="seconds after arming: flood the link (another system's heartbeats and noise)")
    ap.add_argument("--flood-for", type=float, default=2.0)
    ap.add_argument("--sign", default=None, help="MAVLink 2 signing key, 64 hex digits")
    ap.add_argument("--fault", default=None,
                    choices=["stuck", "stop-estimate", "ekf-reset", "leave-offboard", "disarm"],
                    help="at --fault-at s after arming: the estimate frozen bit for bit, the "
                         "estimate stream stopped (the rest goes on), the estimator's position "
                         "reset by 3 m (reset_counter + 1), the pilot's switch to POSCTL, or "
                         "PX4 disarming in offboard (its land detector, its kill switch)")
    ap.add_argument("--fault-at", type=float, default=6.0)
    ap.add_argument("--rate-noise", type=float, default=0.0,
                    help="turbulence on the body rates, rad/s per sqrt(s) (a random walk the "
                         "chain's rate setpoints must correct: what an identification fits)")
    ap.add_argument("--pilot-arms", action="store_true",
                    help="the pilot arms from the RC once offboard is engaged (a serial link: "
                         "the bridge never arms a real flight controller by itself)")
    a = ap.parse_args()
    turbulence = random.Random(1)

    conn = mavutil.mavlink_connection(a.connect, baud=a.baud, source_system=1,
                                      source_component=1, dialect="common")
    # On a serial line nobody may be reading any more (the bridge ends with its flight): a
    # write that cannot go within 50 ms gives up (pymavlink then drops it), as a UDP datagram
    # to nobody would be lost; without this the stand-in blocks on a full pty.
    if hasattr(conn, "port") and hasattr(conn.port, "write_timeout"):
        conn.port.write_timeout = 0.05
    if a.sign:
        # Sign what we send; frames that are not signed with the key are not accepted.
        conn.setup_signing(bytes.fromhex(a.sign), sign_outgoing=True)
    other = mav.MAVLink(None, srcSystem=42, srcComponent=1)
    other.robust_parsing = True
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))

    t0 = time.monotonic()
    rep = {
        "heartbeats": 0, "heartbeat_type": None, "heartbeat_ids": None, "heartbeat_times": [],
        "intervals": {}, "interval_acks": 0,
        "setpoints": 0, "setpoint_times": [], "type_masks": [], "thrusts": [], "targets": [],
        "setpoints_while_flying": 0,
        "mode_requests": [], "arm_requests": [], "sequence": [], "land_requests": 0,
        "heard_mavlink2_at": None, "sent_mavlink1": 0,
        "armed_at": None, "offboard_at": None, "failsafe_at": None, "landed_at": None,
        "silence": None, "hover_u": [], "odometry_sent": 0, "noise_sent": 0,
        "fault_at": None, "zero_thrust_airborne": 0, "extended_sys_state_sent": 0,
    }
    frozen = None
    reset_offset = 0.0
    reset_counter = 0
    p = [0.0, 0.0, 0.0]
    v = [0.0, 0.0, 0.0]
    q = (1.0, 0.0, 0.0, 0.0)
    w = [0.0, 0.0, 0.0]
    u = 0.0
    w_sp = [0.0, 0.0, 0.0]
    q_sp = None
    armed = False
    mode = (3 << 16)  # POSCTL
    last_sp = None
    stream_since = None
    intervals = {}
    next_send = {}
    next_hb = 0.0
    next_noise = 2.0
    heard_v2 = False
    silence = None
    last = time.monotonic()

    def now():
        return time.monotonic() - t0

    def ack(cmd, result):
        conn.mav.command_ack_send(cmd, result)

    while not stop["now"] and now() < a.duration:
        t = now()
        quiet = silence is not None and silence[0] <= t < silence[1]
        # Receive everything pending.
        while True:
            try:
                m = conn.recv_match(blocking=False)
            except OSError:
                # A TCP peer that went away (the bridge ends with its flight): PX4 carries on.
                rep["peer_gone_at"] = rep.get("peer_gone_at") or t
                m = None
            if m is None:
                break
            typ = m.get_type()
            if typ == "BAD_DATA":
                continue
            if m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                continue  # our own echo on a shared medium
            if not heard_v2 and getattr(m, "_header", None) is not None and m.get_msgbuf()[0] == 0xFD:
                heard_v2 = True
                rep["heard_mavlink2_at"] = t
            if typ == "HEARTBEAT":
                rep["heartbeats"] += 1
                rep["heartbeat_type"] = m.type
                rep["heartbeat_ids"] = [m.get_srcSystem(), m.get_srcComponent()]
                rep["heartbeat_times"].append(t)
            elif typ == "SET_ATTITUDE_TARGET":
                rep["setpoints"] += 1
                rep["setpoint_times"].append(t)
                if m.type_mask not in rep["type_masks"]:
                    rep["type_masks"].append(m.type_mask)
                rep["thrusts"].append(m.thrust)
                tgt = [m.target_system, m.target_component]
                if tgt not in rep["targets"]:
                    rep["targets"].append(tgt)
                last_sp = t
                if stream_since is None:
                    stream_since = t
                if armed and p[2] < -0.05 and m.thrust <= 0.0:
                    # PX4 says in air (EXTENDED_SYS_STATE) and is told to cut its thrust.
                    rep["zero_thrust_airborne"] += 1
                if mode == OFFBOARD and armed:
                    rep["setpoints_while_flying"] += 1
                    if m.type_mask & 7 == 7:
                        # The attitude interface (body rates ignored): PX4's attitude loop.
                        rep["attitude_setpoints_flying"] = rep.get("attitude_setpoints_flying", 0) + 1
                        q_sp = tuple(m.q)
                    else:
                        if rep.get("attitude_setpoints_flying"):
                            rep["rates_after_attitude"] = rep.get("rates_after_attitude", 0) + 1
                        q_sp = None
                        w_sp = [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate]
                    u = m.thrust
            elif typ == "COMMAND_LONG" and a.no_ack:
                rep.setdefault("unanswered", []).append(m.command)
            elif typ == "COMMAND_LONG":
                c = m.command
                if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    mid, us = int(m.param1), m.param2
                    intervals[mid] = 1e6 / us if us > 0 else 0.0
                    rep["intervals"][str(mid)] = intervals[mid]
                    rep["interval_acks"] += 1
                    ack(c, mav.MAV_RESULT_ACCEPTED)
                elif c == mav.MAV_CMD_DO_SET_MODE:
                    streamed = 0.0 if stream_since is None else t - stream_since
                    rep["mode_requests"].append({"t": t, "custom_main": m.param2,
                                                 "stream_s": streamed})
                    if int(m.param2) == 6:
                        if last_sp is not None and t - last_sp < 0.5 and streamed > 0.5:
                            mode = OFFBOARD
                            rep["offboard_at"] = t
                            rep["sequence"].append("offboard")
                            ack(c, mav.MAV_RESULT_ACCEPTED)
                            if a.pilot_arms and not armed:
                                armed = True
                                rep["armed_at"] = t
                                rep["sequence"].append("pilot arms")
                                next_hb = t
                        else:
                            conn.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL,
                                                     b"Switching to Offboard is currently not available")
                            ack(c, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                    elif int(m.param2) == 4:
                        mode = LAND if int(m.param3) == 6 else LOITER
                        rep["mode_requests"][-1]["custom_sub"] = m.param3
                        ack(c, mav.MAV_RESULT_ACCEPTED)
                    else:
                        ack(c, mav.MAV_RESULT_UNSUPPORTED)
                elif c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    rep["arm_requests"].append({"t": t, "arm": m.param1, "mode": mode})
                    if m.param1 == 1.0:
                        rep["sequence"].append("arm")
                        if a.refuse_arm:
                            conn.mav.statustext_send(mav.MAV_SEVERITY_CRITICAL,
                                                     b"Arming denied: Preflight checks failed")
                            ack(c, mav.MAV_RESULT_DENIED)
                        else:
                            armed = True
                            rep["armed_at"] = t
                            if a.silent_at is not None:
                                silence = (t + a.silent_at, t + a.silent_at + a.silent_for)
                            ack(c, mav.MAV_RESULT_ACCEPTED)
                    else:
                        armed = False
                        ack(c, mav.MAV_RESULT_ACCEPTED)
                elif c == mav.MAV_CMD_NAV_LAND:
                    rep["land_requests"] += 1
                    mode = LAND
                    ack(c, mav.MAV_RESULT_ACCEPTED)
                else:
                    ack(c, mav.MAV_RESULT_UNSUPPORTED)

        # The fault, at --fault-at s after arming.
        if a.fault and rep["armed_at"] is not None and rep["fault_at"] is None \
                and t >= rep["armed_at"] + a.fault_at:
            rep["fault_at"] = t
            if a.fault == "stuck":
                frozen = (list(p), q, list(v), list(w))
            elif a.fault == "ekf-reset":
                reset_offset = 3.0
                reset_counter += 1
            elif a.fault == "leave-offboard":
                mode = (3 << 16)  # POSCTL: the pilot's switch; PX4 tells at once
                rep["left_offboard_at"] = t
                next_hb = t
            elif a.fault == "disarm":
                armed = False
                rep["disarmed_at"] = t
                next_hb = t
        # PX4's offboard-loss failsafe: no setpoint for 1 s in offboard → hold.
        if mode == OFFBOARD and armed and last_sp is not None and t - last_sp > 1.0:
            mode = LOITER
            rep["failsafe_at"] = t
        if last_sp is not None and t - last_sp > 0.5:
            stream_since = None

        # The vehicle.
        dt = min(time.monotonic() - last, 0.02)
        last = time.monotonic()
        if armed and mode == OFFBOARD:
            if q_sp is not None:
                # PX4's attitude loop: the error quaternion q^-1 q_sp, rates 2 K sign(w) v,
                # K = 6.5 (MC_ROLL_P's default), into the same rate loop.
                w0, x0, y0, z0 = q
                w1, x1, y1, z1 = q_sp
                ew = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
                ev = (w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1,
                      w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1,
                      w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1)
                sgn = 1.0 if ew >= 0 else -1.0
                w_sp = [2.0 * 6.5 * sgn * c for c in ev]
            for i in range(3):
                w[i] += (w_sp[i] - w[i]) * min(dt / 0.05, 1.0)
                if a.rate_noise > 0.0:
                    w[i] += a.rate_noise * turbulence.gauss(0.0, 1.0) * math.sqrt(dt)
            thrust = u
        elif armed and mode in (LOITER, LAND, 3 << 16):
            # PX4's own controllers: level, hold or descend.
            w = [0.0, 0.0, 0.0]
            q = (1.0, 0.0, 0.0, 0.0)
            vz = 0.7 if mode == LAND else 0.0
            v = [0.0, 0.0, vz]
            thrust = a.hover_thrust
        else:
            w = [0.0, 0.0, 0.0]
            thrust = 0.0
        dq = qmul(q, (0.0, w[0], w[1], w[2]))
        q = tuple(q[i] + 0.5 * dq[i] * dt for i in range(4))
        n = math.sqrt(sum(c * c for c in q))
        q = tuple(c / n for c in q)
        R = rot(q)
        f = thrust / a.hover_thrust * G
        acc = [0.0, 0.0, 0.0]
        if armed and mode == OFFBOARD:
            acc = [-f * R[i][2] - 0.3 * v[i] + (G if i == 2 else 0.0) for i in range(3)]
            for i in range(3):
                v[i] += acc[i] * dt
        for i in range(3):
            p[i] += v[i] * dt
        if p[2] >= 0.0:
            p[2] = 0.0
            if v[2] > 0.0:
                v = [0.0, 0.0, 0.0]
            if armed and mode == LAND:
                armed = False
                rep["landed_at"] = t
            if armed and mode == OFFBOARD and acc[2] >= 0:
                w = [0.0, 0.0, 0.0]
                q = (1.0, 0.0, 0.0, 0.0)
                acc = [0.0, 0.0, 0.0]
        if armed and mode == OFFBOARD and abs(v[2]) < 0.05 and -p[2] > 1.0:
            rep["hover_u"].append(u)

        if quiet:
            if rep["silence"] is None:
                rep["silence"] = {"start": silence[0], "end": silence[1],
                                  "setpoints_during": []}
            during = rep["silence"]["setpoints_during"]
            if last_sp is not None and last_sp >= silence[0] and (not during or during[-1] != last_sp):
                during.append(last_sp)
            time.sleep(0.002)
            continue
        if silence is not None and rep["silence"] is not None and "resumed_at" not in rep["silence"] and t >= silence[1] and last_sp is not None and last_sp > silence[1]:
            rep["silence"]["resumed_at"] = last_sp

        # Send what is due.
        if t >= next_hb:
            next_hb = t + 1.0
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, mode,
                                    mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY,
                                    force_mavlink1=not heard_v2)
            if not heard_v2:
                rep["sent_mavlink1"] += 1
        usec = int(t * 1e6)
        # PX4 streams several messages on an onboard link unasked (ATTITUDE among them).
        if t >= next_send.get("attitude", 0.0):
            next_send["attitude"] = t + 0.1
            roll = math.atan2(2 * (q[0] * q[1] + q[2] * q[3]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
            pitch = math.asin(max(-1.0, min(1.0, 2 * (q[0] * q[2] - q[3] * q[1]))))
            yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
            conn.mav.attitude_send(int(t * 1e3), roll, pitch, yaw, w[0], w[1], w[2])
        for mid, hz in intervals.items():
            if hz <= 0:
                continue
            if t < next_send.get(mid, 0.0):
                continue
            next_send[mid] = max(next_send.get(mid, 0.0) + 1.0 / hz, t)
            if mid == 331:
                if a.fault == "stop-estimate" and rep["fault_at"] is not None:
                    continue
                # As PX4 (streams/ODOMETRY.hpp): pose and velocity in LOCAL_NED.
                cov = [float("nan")] + [0.0] * 20
                ep, eq, ev, ew = frozen if frozen is not None else (p, q, v, w)
                conn.mav.odometry_send(usec, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_NED,
                                       ep[0], ep[1], ep[2] + reset_offset, list(eq),
                                       ev[0], ev[1], ev[2], ew[0], ew[1], ew[2], cov, cov,
                                       reset_counter)
                rep["odometry_sent"] += 1
            elif mid == 245:
                landed = (mav.MAV_LANDED_STATE_IN_AIR if armed and p[2] < -0.05
                          else mav.MAV_LANDED_STATE_ON_GROUND)
                conn.mav.extended_sys_state_send(mav.MAV_VTOL_STATE_UNDEFINED, landed)
                rep["extended_sys_state_sent"] += 1
            elif mid == 32:
                conn.mav.local_position_ned_send(int(t * 1e3), p[0], p[1], p[2], v[0], v[1], v[2])
            elif mid == 31:
                conn.mav.attitude_quaternion_send(int(t * 1e3), q[0], q[1], q[2], q[3],
                                                  w[0], w[1], w[2])
            elif mid == 105:
                sf = [acc[i] - (G if i == 2 else 0.0) for i in range(3)]
                fb = [sum(R[j][i] * sf[j] for j in range(3)) for i in range(3)]
                conn.mav.highres_imu_send(usec, fb[0], fb[1], fb[2], w[0], w[1], w[2],
                                          0, 0, 0, 1013.0, 0, 0, 20.0, 0)
        if a.flood_at is not None and rep["armed_at"] is not None:
            fs = rep["armed_at"] + a.flood_at
            if fs <= t < fs + a.flood_for:
                fl = rep.setdefault("flood", {"start": fs, "end": fs + a.flood_for, "sent": 0})
                hb = other.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(other)
                for _ in range(50):
                    conn.write(hb)
                    conn.write(bytes([0xFD, 0xFF]) + os.urandom(60))
                fl["sent"] += 100
        if t >= next_noise:
            next_noise = t + 2.0
            # A message id the common dialect does not know (42000), a bad checksum, and a
            # heartbeat of another system.
            frame = bytes([0xFD, 4, 0, 0, 0, 1, 1]) + struct.pack("<I", 42000)[:3] + b"\x01\x02\x03\x04" + b"\x55\xaa"
            conn.write(frame)
            hb = other.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(other)
            bad = bytearray(hb)
            bad[-1] ^= 0xFF
            conn.write(bytes(bad))
            conn.write(hb)
            rep["noise_sent"] += 3
        time.sleep(0.002)

    rep["ended_at"] = now()
    rep["armed_final"] = armed
    with open(a.report, "w") as f:
        json.dump(rep, f)


if __name__ == "__main__":
    sys.exit(main())
