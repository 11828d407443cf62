"""Timing, not a test: the browser ground station (`gcs web`) in Debian's headless Chromium.

    target/ci-venv/bin/python bench/web_ground_station.py --vehicles 1
    target/ci-venv/bin/python bench/web_ground_station.py --vehicles 5

Starts VEHICLES real-time stacks with a ground link each (one vehicle: `gcs web` connects to
its ground link; more: every ground link connects to a `gcs router`, and `gcs web` to the
router, as a fleet is flown), `gcs web`, and Chromium (selenium, chromedriver) on the page with
`?bench`, where the page times itself. Prints one JSON object:

- telemetry: each sample of the selected vehicle (state and tracking, 50 Hz each) from the
  ground link's publication (the sample's Zenoh timestamp, the ground link's clock) to the
  animation frame that draws it, p50 / p99 [ms], while the page receives every vehicle's
  telemetry; and the part of it from gcs web's forwarding (its wall clock, in the event). One
  machine, one clock: on two machines the first figure includes their clocks' offset.
- gain change: COUNT changes of PID's kp (alternating two values) from the button press to the
  frame that draws the vehicle's answer, p50 / p99 [ms], against `gcs bench`'s round trip
  (query → applied in position_control → reply) in the same run: the baseline.
- the page's CPU share: every Chromium process's CPU time over the telemetry window, per
  wall second (1.0 = one core).

Every child is stopped at the end (SIGTERM, then SIGKILL).
"""

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TICK = os.sysconf("SC_CLK_TCK")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pct(xs, q):
    xs = sorted(xs)
    return xs[round((len(xs) - 1) * q)] if xs else None


def wait(what, cond, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            v = cond()
            if v:
                return v
        except Exception:
            pass
        time.sleep(0.1)
    sys.exit(f"bench: {what}: not within {timeout} s")


def cpu_ticks(marker):
    """utime + stime of every process whose command line holds `marker`."""
    total = 0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if marker.encode() not in f.read():
                    continue
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
        except (OSError, IndexError, ValueError):
            continue
    return total


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--vehicles", type=int, default=1)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--count", type=int, default=50, help="gain changes, each way")
    p.add_argument("--bin", default=os.path.join(ROOT, "target", "release"))
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--chromedriver", default="/usr/bin/chromedriver")
    a = p.parse_args()
    quadstack, gcs = os.path.join(a.bin, "quadstack"), os.path.join(a.bin, "gcs")
    tmp = tempfile.mkdtemp(prefix="quadstack-webbench-")
    children = []

    def start(args, **kw):
        c = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **kw)
        children.append(c)
        return c

    try:
        router = None
        if a.vehicles > 1:
            router = f"tcp/127.0.0.1:{free_port()}"
            start([gcs, "router", "--listen", router])
        listen = None
        for i in range(1, a.vehicles + 1):
            port = free_port()
            listen = listen or f"tcp/127.0.0.1:{port}"
            connect = f'connect = ["{router}"]\n' if router else ""
            dep = os.path.join(tmp, f"v{i}.toml")
            with open(dep, "w") as f:
                f.write(
                    'mode = "realtime"\n'
                    'processes = ["hil_bridge", "estimator", "position_control", "attitude_control", "ground_link"]\n'
                    f'[ground_link]\nlisten = "tcp/127.0.0.1:{port}"\nvehicle_id = "{i}"\n'
                    f"telemetry_hz = 50.0\n{connect}"
                    '[flight]\nlaw = "PID"\nduration_s = 3600.0\ntrajectory = { kind = "circular" }\n'
                    # The fleet test's low rates (a PX4 deployment's): five stacks share 2 cores.
                    "[flight.rates]\nplant_hz = 100\nattitude_hz = 100\nposition_hz = 50\n"
                )
            start([quadstack, "up", "--deployment", dep, "--instance", f"webbench{i}x{os.getpid()}"])
        endpoint = router or listen
        http = free_port()
        start([gcs, "--connect", endpoint, "web", "--listen", f"127.0.0.1:{http}"])
        wait("gcs web listening", lambda: socket.create_connection(("127.0.0.1", http), 0.2), 30)

        marker = os.path.join(tmp, "chromium-profile")
        o = Options()
        o.binary_location = a.chromium
        for arg in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                    "--no-first-run", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync", "--window-size=1400,1000",
                    f"--user-data-dir={marker}"]:
            o.add_argument(arg)
        d = webdriver.Chrome(service=Service(a.chromedriver), options=o)
        try:
            d.get(f"http://127.0.0.1:{http}/?bench")
            d.find_element(By.ID, "connect").click()
            rows = "#fleet tbody tr"
            wait(f"{a.vehicles} vehicles in the fleet list",
                 lambda: len(d.find_elements(By.CSS_SELECTOR, rows)) >= a.vehicles, 120)
            d.find_element(By.CSS_SELECTOR, "#fleet tr[data-vehicle='1']").click()
            wait("the commands enabled", lambda: "commands enabled" in d.find_element(By.ID, "role").text, 30)
            time.sleep(3.0)  # warm-up, then the measured window
            d.execute_script("window.quadstackBench.latency_ms.length = 0;"
                             "window.quadstackBench.published_ms.length = 0")
            c0, t0 = cpu_ticks(marker), time.monotonic()
            time.sleep(a.seconds)
            c1, t1 = cpu_ticks(marker), time.monotonic()
            lat = d.execute_script("return window.quadstackBench.latency_ms.slice()")
            pub = d.execute_script("return window.quadstackBench.published_ms.slice()")
            cpu = (c1 - c0) / TICK / (t1 - t0)

            kp = d.find_element(By.ID, "gain-kp")
            base = float(kp.get_attribute("value"))
            gans = d.find_element(By.ID, "gans")
            for n in range(2 * a.count):
                kp = d.find_element(By.ID, "gain-kp")
                kp.click()
                kp.send_keys(Keys.CONTROL, "a")
                kp.send_keys(str(base * (1.1 if n % 2 == 0 else 1.0)))
                before = gans.get_attribute("data-answers") or "0"
                d.find_element(By.ID, "gapply").click()
                wait("the answer", lambda: (gans.get_attribute("data-answers") or "0") != before, 10)
                if not gans.text.startswith("applied"):
                    sys.exit(f"bench: a gain change was refused: {gans.text}")
            gain = d.execute_script("return window.quadstackBench.gain_ms.slice()")
        finally:
            d.quit()

        g = subprocess.run([gcs, "--connect", endpoint, "--vehicle", "1", "bench", "--law", "PID",
                            "--count", str(a.count)], capture_output=True, text=True, timeout=300)
        if g.returncode != 0:
            sys.exit(f"bench: gcs bench failed: {g.stderr}")
        gb = json.loads(g.stdout)["gain_set_round_trip_us"]
        out = {
            "vehicles": a.vehicles,
            "seconds": a.seconds,
            "telemetry_published_to_drawn_ms": {
                "samples": len(pub), "per_s": len(pub) / a.seconds,
                "p50": pct(pub, 0.5), "p99": pct(pub, 0.99), "max": max(pub) if pub else None,
            },
            "telemetry_forwarded_to_drawn_ms": {
                "samples": len(lat), "per_s": len(lat) / a.seconds,
                "p50": pct(lat, 0.5), "p99": pct(lat, 0.99), "max": max(lat) if lat else None,
            },
            "gain_change_button_to_answer_drawn_ms": {
                "count": len(gain), "p50": pct(gain, 0.5), "p99": pct(gain, 0.99),
            },
            "gcs_bench_gain_set_round_trip_ms": {"p50": gb["p50"] / 1e3, "p99": gb["p99"] / 1e3},
            "ratio_page_over_gcs": {
                "p50": pct(gain, 0.5) / (gb["p50"] / 1e3), "p99": pct(gain, 0.99) / (gb["p99"] / 1e3),
            },
            "chromium_cpu_share": cpu,
        }
        print(json.dumps(out))
    finally:
        for c in reversed(children):
            c.send_signal(signal.SIGTERM)
        end = time.monotonic() + 10
        for c in children:
            try:
                c.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.kill()
                c.wait()


if __name__ == "__main__":
    main()
