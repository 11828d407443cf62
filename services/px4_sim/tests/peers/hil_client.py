#!/usr/bin/env python3
"""A stand-in PX4 as the client of quadstack's HIL server (px4_sim), written with pymavlink.

PX4 SITL connects to its simulator on TCP 4560, reads HIL_SENSOR / HIL_GPS /
HIL_STATE_QUATERNION and answers each HIL_SENSOR with HIL_ACTUATOR_CONTROLS (lockstep). This
client does the same, with scripted motor outputs, and prints one JSON report on stdout.

Modes:
  check       boot (no answers), then lockstep: motors 0, full throttle, full but disarmed
  silent      connect and send nothing; report when the server drops us
  bad         garbage bytes, NaN and out-of-range outputs (the plant must not step on them),
              then valid ones
  second      connect while another client is served: report that we were refused
  reconnect   lockstep a while, disconnect, connect again and be served
"""

import argparse
import hashlib
import json
import math
import os
import socket
import struct
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED


def connect(port, timeout=20.0):
    """The HIL link to the simulator. `m.closed` turns true when the simulator closes it:
    pymavlink (2.4) without autoreconnect neither raises nor drops the socket on an orderly
    close (EOF), only on a reset, so a client that waited for one of those ran on until its
    own timeout whenever the simulator's last close was an orderly one."""
    end = time.time() + timeout
    while True:
        try:
            m = mavutil.mavlink_connection(
                "tcp:127.0.0.1:%d" % port, source_system=1, source_component=1, dialect="common"
            )
        except (ConnectionRefusedError, OSError):
            if time.time() > end:
                raise
            time.sleep(0.05)
            continue
        m.closed = False

        def eof():
            m.closed = True

        m.handle_eof = eof
        return m


def recv(m, types, timeout=5.0):
    msg = m.recv_match(type=types, blocking=True, timeout=timeout)
    if msg is None:
        raise SystemExit("no %s within %.1f s" % (types, timeout))
    return msg


def answer(m, t_us, c, armed=True):
    controls = [float(x) for x in c] + [0.0] * (16 - len(c))
    m.mav.hil_actuator_controls_send(t_us, controls, ARMED if armed else 0, 0)


def payload_digest(h, msg):
    """Fold a HIL_SENSOR's fields but its time into the digest (the boot's length differs)."""
    d = msg.to_dict()
    d.pop("time_usec", None)
    h.update(repr(sorted(d.items())).encode())


class Flight:
    """Lockstep: answer each HIL_SENSOR; track altitude from HIL_STATE_QUATERNION."""

    def __init__(self, m):
        self.m = m
        self.alt_mm = None
        self.vz = None
        self.sensor_dt = []
        self.last_t = None
        self.gps_between = []
        self.since_gps = 0
        self.gps = None
        self.zacc = []
        self.digest = hashlib.sha256()

    def step(self, controls, armed=True, n=250):
        for _ in range(n):
            while True:
                msg = recv(self.m, ["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION"])
                t = msg.get_type()
                if t == "HIL_STATE_QUATERNION":
                    self.alt_mm = msg.alt
                    self.vz = msg.vz
                elif t == "HIL_GPS":
                    self.gps = msg
                    self.gps_between.append(self.since_gps)
                    self.since_gps = 0
                else:
                    break
            if self.last_t is not None:
                self.sensor_dt.append(msg.time_usec - self.last_t)
            self.last_t = msg.time_usec
            self.since_gps += 1
            self.zacc.append(msg.zacc)
            payload_digest(self.digest, msg)
            answer(self.m, msg.time_usec, controls, armed)


def check(port):
    m = connect(port)
    out = {}
    # Boot: PX4 reads sensors for a while before its outputs run; the server free-runs.
    t0 = time.time()
    dts, zs, gps, last = [], [], None, None
    n = 0
    while n < 100:
        msg = recv(m, ["HIL_SENSOR", "HIL_GPS"])
        if msg.get_type() == "HIL_GPS":
            gps = msg
            continue
        if last is not None:
            dts.append(msg.time_usec - last)
        last = msg.time_usec
        zs.append(msg.zacc)
        if n == 0:
            first = msg
        n += 1
    wall = time.time() - t0
    out["boot_sensor_dt_us"] = sorted(set(dts))
    out["boot_wall_rate_hz"] = 99 / wall
    out["boot_zacc_mean"] = sum(zs) / len(zs)
    out["fields_updated"] = first.fields_updated
    out["abs_pressure_hpa"] = first.abs_pressure
    out["pressure_alt_m"] = first.pressure_alt
    out["mag_gauss"] = [first.xmag, first.ymag, first.zmag]
    out["temperature_c"] = first.temperature
    out["gps"] = None if gps is None else {
        "lat": gps.lat, "lon": gps.lon, "alt_mm": gps.alt, "fix_type": gps.fix_type,
        "satellites": gps.satellites_visible, "eph": gps.eph, "epv": gps.epv,
    }
    f = Flight(m)
    f.last_t = last
    # Armed, motors at 0: on the ground, nothing moves.
    f.step([0, 0, 0, 0], True, 250)
    out["rest_alt_mm"] = f.alt_mm
    out["rest_zacc_mean"] = sum(f.zacc) / len(f.zacc)
    # Full throttle for 1 s: it climbs.
    f.zacc = []
    f.step([1, 1, 1, 1], True, 250)
    out["full_alt_mm"] = f.alt_mm
    out["full_vz_cm_s"] = f.vz
    out["full_zacc_mean"] = sum(f.zacc) / len(f.zacc)
    # Full outputs but disarmed: the rotors stop, the climb ends.
    f.step([1, 1, 1, 1], False, 250)
    out["disarmed_vz_cm_s"] = f.vz
    # Still disarmed: it falls back onto the ground and rests there (no sinking, no bounce).
    lowest = None
    for _ in range(750):
        f.step([0, 0, 0, 0], False, 1)
        if f.alt_mm is not None:
            lowest = f.alt_mm if lowest is None else min(lowest, f.alt_mm)
    out["landed_alt_mm"] = f.alt_mm
    out["landed_vz_cm_s"] = f.vz
    out["lowest_alt_mm"] = lowest
    # And takes off again.
    f.step([1, 1, 1, 1], True, 250)
    out["again_alt_mm"] = f.alt_mm
    out["lockstep_sensor_dt_us"] = sorted(set(f.sensor_dt))
    out["sensors_between_gps"] = sorted(set(f.gps_between[1:]))
    out["lockstep_digest"] = f.digest.hexdigest()
    out["lockstep_last_time_us"] = f.last_t
    m.close()
    return out


def silent(port):
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    t0 = time.time()
    s.settimeout(30)
    got = 0
    while True:
        try:
            b = s.recv(65536)
        except socket.timeout:
            return {"dropped_after_s": None, "bytes": got}
        if not b:
            return {"dropped_after_s": time.time() - t0, "bytes": got}
        got += len(b)


def bad(port):
    m = connect(port)
    f = Flight(m)
    out = {}
    # Into lockstep with valid outputs (armed, motors 0).
    f.step([0, 0, 0, 0], True, 50)
    alt0 = f.alt_mm
    # Garbage: random bytes and a frame with a broken checksum; the server keeps serving.
    # No MAVLink start byte (0xFD, 0xFE) in the garbage: one could claim a length that swallows
    # the NaN answer below into a frame with a bad checksum (seen once in CI).
    m.write(bytes(b for b in os.urandom(900) if b not in (0xFD, 0xFE))[:300])
    bogus = bytearray(mav.MAVLink_hil_actuator_controls_message(1, [1.0] * 16, ARMED, 0).pack(m.mav))
    bogus[-1] ^= 0xFF
    m.write(bytes(bogus))
    # A NaN output and an out-of-range one: refused; the plant must not step on them, so no
    # new HIL_SENSOR comes in lockstep.
    msg = recv(m, ["HIL_SENSOR"])
    answer(m, msg.time_usec, [float("nan"), 1.0, 1.0, 1.0])
    answer(m, msg.time_usec, [1.0, 1.0, 7.0, 1.0])
    stepped_on_bad = m.recv_match(type=["HIL_SENSOR"], blocking=True, timeout=1.0) is not None
    out["stepped_on_bad"] = stepped_on_bad
    # A valid answer: the plant steps again.
    answer(m, msg.time_usec, [0, 0, 0, 0])
    f.last_t = msg.time_usec
    f.step([0, 0, 0, 0], True, 50)
    out["alt_moved_mm"] = abs(f.alt_mm - alt0) if alt0 is not None and f.alt_mm is not None else None
    out["served_after"] = True
    m.close()
    return out


def second(port):
    # The first client: lockstep at rest in a thread-free way (answer a few, keep open).
    m = connect(port)
    f = Flight(m)
    f.step([0, 0, 0, 0], True, 20)
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    # The first is still served (lockstep goes on while the second is turned away).
    f.step([0, 0, 0, 0], True, 20)
    s.settimeout(5)
    try:
        b = s.recv(65536)
        refused = (b == b"")
    except ConnectionResetError:
        refused = True
    except socket.timeout:
        refused = False
    f.step([0, 0, 0, 0], True, 20)
    m.close()
    return {"second_refused": refused, "first_still_served": True}


def reconnect(port):
    m = connect(port)
    f = Flight(m)
    f.step([0, 0, 0, 0], True, 50)
    t1 = f.last_t
    m.close()
    m = connect(port)
    msg = recv(m, ["HIL_SENSOR"], timeout=10)
    g = Flight(m)
    g.last_t = msg.time_usec
    answer(m, msg.time_usec, [0, 0, 0, 0])
    g.step([0, 0, 0, 0], True, 50)
    m.close()
    return {"first_last_time_us": t1, "second_first_time_us": msg.time_usec, "served_again": True}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--mode", default="check")
    a = ap.parse_args()
    fn = {"check": check, "silent": silent, "bad": bad, "second": second, "reconnect": reconnect}[a.mode]
    print(json.dumps(fn(a.port)))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
