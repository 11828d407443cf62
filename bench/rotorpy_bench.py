#!/usr/bin/env python3
"""Baseline: wall-clock cost of simulating quadstack's reference flights in RotorPy.

Setup (outside the project; nothing here is installed by the project's own files):
    python3 -m venv /tmp/rotorpy-venv
    /tmp/rotorpy-venv/bin/pip install rotorpy          # written against rotorpy 3.0.0
    /tmp/rotorpy-venv/bin/python bench/rotorpy_bench.py --repeats 5               # 100 Hz
    /tmp/rotorpy-venv/bin/python bench/rotorpy_bench.py --repeats 5 --rate-hz 1000

What is simulated (RotorPy public API only, everything at RotorPy's defaults unless stated):
  * vehicle    rotorpy.vehicles.multirotor.Multirotor(quad_params) with
               rotorpy.vehicles.crazyflie_params.quad_params (the parameter set that
               RotorPy's own examples and environments.py's __main__ use; Multirotor has
               no default parameter set of its own). Defaults kept: control abstraction
               'cmd_motor_speeds', aero=True, no ground, integrator_kwargs={'method':'RK45'}.
  * controller rotorpy.controllers.quadrotor_control.SE3Control(quad_params)
  * wind       none (Environment defaults to rotorpy.wind.default_winds.NoWind)
  * sensors    Environment's defaults: a noisy Imu and MotionCapture are still evaluated
               every step inside rotorpy.simulate.simulate (control uses the true state,
               use_mocap=False), plus the NullEstimator. That per-step work is part of the
               RotorPy loop as users run it, so it is included in the timing.
  * hover      rotorpy.trajectories.hover_traj.HoverTraj(x0=[0,0,2]); starts at rest at
               (0,0,2) (ENU, z up) with rotors at hover speed sqrt(m g / (4 k_eta)).
  * circle     rotorpy.trajectories.circular_traj.ThreeDCircularTraj with center (0,0,2),
               radius (2,2,0), freq 0.5/(2 pi) Hz on x and y: x = 2cos(0.5t), y = 2sin(0.5t),
               z = 2 exactly (its z term is radius[2]*sin(.) = 0), yaw = 0. It provides the
               flat outputs x..x_ddddot, yaw, yaw_dot that SE3Control needs, so no custom
               trajectory class was necessary. Starts on the trajectory: x(0) = (2,0,2),
               v(0) = (0,1,0), level, rotors at hover speed (--circle-start rest: v = 0).

How RotorPy integrates (read from rotorpy 3.0.0 source):
  Environment(sim_rate=100) is the default -> t_step = 0.01 s. simulate() is a Python loop;
  each step calls Multirotor.step(), which holds the motor command constant (zero-order
  hold) and calls scipy.integrate.solve_ivp(f, (0, t_step), s, method='RK45') afresh, i.e.
  adaptive Dormand-Prince with scipy's default rtol=1e-3, atol=1e-6, no first_step/max_step,
  on the 20-dim state [x, v, q, w, wind, rotor_speeds]; the quaternion is renormalised after.

API notes / adaptations:
  * Environment.run() defaults to terminate=None, which ends the run as soon as the vehicle
    is near hover at the trajectory end point (the hover flight would stop after ~1 s);
    we pass terminate=False so every run covers the full 60 s.
  * simulate() stops when the accumulated time (a float sum of t_step) is >= t_final; the
    number of steps actually taken is reported in "steps".
  * Timed region: Environment.run(t_final=60, terminate=False) only. It also builds a
    Plotter object (cheap, no plotting) and merges per-step dicts into arrays; constructing
    Multirotor/SE3Control/trajectory/Environment (imports, default sensors) is setup and
    excluded. A fresh Environment is built for every repeat.
  * p99_s is numpy.percentile(..., 99) over the repeats (linear interpolation); with 5
    repeats it is essentially the maximum.
  * realtime_factor = simulated seconds / wall seconds (>1 means faster than real time).
"""

import argparse
import json
import math
import platform
import sys
import time

import numpy as np


def build_env(scenario, rate_hz, circle_start):
    from rotorpy.environments import Environment
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj

    hover_speed = math.sqrt(quad_params["mass"] * 9.81 / (quad_params["num_rotors"] * quad_params["k_eta"]))
    rotor_speeds = np.full(quad_params["num_rotors"], hover_speed)

    if scenario == "hover":
        traj = HoverTraj(x0=np.array([0.0, 0.0, 2.0]))
        x0 = np.array([0.0, 0.0, 2.0])
        v0 = np.zeros(3)
    elif scenario == "circle":
        omega = 0.5  # rad/s
        traj = ThreeDCircularTraj(center=np.array([0.0, 0.0, 2.0]),
                                  radius=np.array([2.0, 2.0, 0.0]),
                                  freq=np.array([omega, omega, 0.0]) / (2 * np.pi))
        x0 = np.array([2.0, 0.0, 2.0])
        v0 = np.array([0.0, 2.0 * omega, 0.0]) if circle_start == "on-traj" else np.zeros(3)
    else:
        raise ValueError(scenario)

    initial_state = {"x": x0, "v": v0, "q": np.array([0.0, 0.0, 0.0, 1.0]),
                     "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": rotor_speeds}
    vehicle = Multirotor(quad_params, initial_state=initial_state)
    controller = SE3Control(quad_params)
    env = Environment(vehicle=vehicle, controller=controller, trajectory=traj,
                      wind_profile=None, sim_rate=rate_hz)
    return env, traj


def run_scenario(scenario, rate_hz, t_final, repeats, warmup, circle_start):
    walls = []
    result = traj = None
    for i in range(warmup + repeats):
        env, traj = build_env(scenario, rate_hz, circle_start)
        t0 = time.perf_counter()
        result = env.run(t_final=t_final, terminate=False, plot=False, animate_bool=False, verbose=False)
        wall = time.perf_counter() - t0
        if i >= warmup:
            walls.append(wall)
    t = result["time"]
    x = result["state"]["x"]
    des = np.array([traj.update(tk)["x"] for tk in t])
    err = np.linalg.norm(x - des, axis=1)
    half = t >= t[-1] / 2
    median = float(np.median(walls))
    stats = {
        "wall_s": [round(w, 4) for w in walls],
        "median_s": round(median, 4),
        "p99_s": round(float(np.percentile(walls, 99)), 4),
        "realtime_factor_median": round(float(t[-1]) / median, 3),
        "steps": int(len(t) - 1),
        "sim_t_final_s": round(float(t[-1]), 6),
        "us_per_step_median": round(1e6 * median / (len(t) - 1), 1),
        "exit": result["exit"].value,
    }
    tracking = {
        "final_position_error_m": float(err[-1]),
        "rms_error_second_half_m": float(np.sqrt(np.mean(err[half] ** 2))),
        "final_position_m": [round(float(v), 4) for v in x[-1]],
    }
    return stats, tracking


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rate-hz", type=float, default=100.0,
                    help="simulation step rate; RotorPy's Environment default is 100 Hz")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=0, help="untimed runs per scenario before the timed ones")
    ap.add_argument("--t-final", type=float, default=60.0)
    ap.add_argument("--scenarios", default="hover,circle")
    ap.add_argument("--circle-start", choices=["on-traj", "rest"], default="on-traj")
    ap.add_argument("--seed", type=int, default=0, help="numpy seed (IMU/mocap noise only)")
    args = ap.parse_args()

    np.random.seed(args.seed)
    import rotorpy  # noqa: F401  (import cost excluded from timing)
    try:
        from importlib.metadata import version
        rp_version = version("rotorpy")
    except Exception:
        rp_version = getattr(rotorpy, "__version__", "unknown")
    import scipy

    out = {
        "rotorpy_version": rp_version,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "rate_hz": args.rate_hz,
        "t_final_s": args.t_final,
        "repeats": args.repeats,
        "vehicle": "crazyflie_params, Multirotor defaults (RK45 solve_ivp per step)",
        "runs": {},
        "final_position_error_m": {},
        "tracking": {},
    }
    for sc in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        stats, tracking = run_scenario(sc, args.rate_hz, args.t_final, args.repeats, args.warmup, args.circle_start)
        out["runs"][sc] = stats
        out["final_position_error_m"][sc] = round(tracking["final_position_error_m"], 6)
        out["tracking"][sc] = tracking
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
