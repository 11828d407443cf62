"""The browser ground station in a real Chromium (Debian's, headless, driven by selenium through
chromedriver), against a flying stack behind `gcs web`: what an operator does on the page, and
what the vehicle answers. Run by services/ground_link/tests/web.rs; exits non-zero naming the
first check that failed. Screenshots of each state go to --shots.

Checks, in order:
  1. the `gcs` user's page: the vehicle appears in the fleet, its position updates, the
     thrust and rate setpoints are shown, each gain's range is shown beside its field as the
     vehicle states it (kp: (0, 1000]);
  2. kp changed on the page is applied: the answer's version is one more, the page's gains
     (from telemetry) show the new kp;
  3. an unstable gain (PID ki above kp*kd) shows the vehicle's refusal and changes nothing;
  4. bad input from a page (not JSON, an unknown gain, a NaN, a trajectory outside the
     geofence, an unknown request): each refused with the vehicle's reason, nothing applied;
  5. the `viewer` user's page: every command disabled, and a command forged from it (a fetch
     the page's own buttons would not send) gets no answer from the vehicle: nothing applied;
  6. a flood from one page: refused past its budget (429, counted), the other page still served;
  7. the vehicle's link lost and back: its ground link stopped (SIGSTOP: the link silent), the
     fleet shows the vehicle's last sample ageing; then killed (SIGKILL) and restarted by the
     stack's supervisor, the page's Zenoh session reconnects by itself: the row live again,
     the position moving, a gains read answered with the gains flown (kp = 6, same version);
  8. a law switch and a land from the page: the fleet shows the new law, the vehicle comes down;
     PX4's arm is sent only on its confirmation click (and refused by a stack without PX4);
  9. the page's session ended elsewhere (a logout from another tab): the page says so and asks
     for a login again instead of retrying for ever.
"""

import argparse
import json
import os
import re
import signal
import sys
import time

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import Select

ARGS = None
# The browsers open, for a screenshot of each when a check fails.
OPEN = {}


def fail(what):
    print(f"FAILED: {what}", file=sys.stderr)
    for name, d in OPEN.items():
        try:
            shot(d, f"failed-{name}")
            print(f"  {name}'s page: {d.find_element(By.TAG_NAME, 'body').text!r}", file=sys.stderr)
        except Exception as e:
            print(f"  no screenshot of {name}'s page: {e}", file=sys.stderr)
    sys.exit(1)


def browser():
    o = Options()
    o.binary_location = ARGS.chromium
    for a in [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1400,1000",
    ]:
        o.add_argument(a)
    return webdriver.Chrome(service=Service(ARGS.chromedriver), options=o)


def wait(what, cond, timeout=30.0):
    """Wait for `cond()` to be truthy (its value returned), with a deadline."""
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        try:
            v = cond()
            if v:
                return v
        except Exception as e:  # an element not there yet
            last = e
        time.sleep(0.1)
    fail(f"{what}: not within {timeout} s (last: {last})")


def shot(d, name):
    os.makedirs(ARGS.shots, exist_ok=True)
    d.save_screenshot(os.path.join(ARGS.shots, f"{name}.png"))


def text(d, id_):
    return d.find_element(By.ID, id_).text


def type_into(field, value):
    """Replace a field's text as an operator does: select all, type."""
    field.click()
    field.send_keys(Keys.CONTROL, "a")
    field.send_keys(value)
    if field.get_attribute("value") != value:
        fail(f"typing {value!r} into {field.get_attribute('id')}: it reads {field.get_attribute('value')!r}")


def login(d, user, password):
    d.get(ARGS.url)
    d.find_element(By.ID, "user").send_keys(user)
    d.find_element(By.ID, "password").send_keys(password)
    d.find_element(By.ID, "connect").click()
    wait("the page logged in", lambda: d.find_element(By.ID, "main").is_displayed())
    wait("the telemetry link live", lambda: text(d, "link") == "live")


def open_vehicle(d):
    row = f"#fleet tr[data-vehicle='{ARGS.vehicle}']"
    wait("the vehicle in the fleet list", lambda: d.find_elements(By.CSS_SELECTOR, row))
    d.find_element(By.CSS_SELECTOR, row).click()
    wait("the vehicle's view", lambda: d.find_element(By.ID, "vehicle").is_displayed())


def position(d):
    m = re.search(r"position NED \[([^\]]+)\]", text(d, "now"))
    return [float(x) for x in m.group(1).split(",")] if m else None


def fetch(d, path, body):
    """A request from the page's own JavaScript (its cookie): the status and the JSON answer."""
    return d.execute_async_script(
        """const [path, body, done] = arguments;
        fetch(path, {method: 'POST', body, credentials: 'same-origin'})
          .then(async r => done([r.status, await r.text()]))
          .catch(e => done([0, String(e)]));""",
        path,
        body,
    )


def fetch_get(d, path):
    """A GET from the page's own JavaScript: the body."""
    return d.execute_async_script(
        """const [path, done] = arguments;
        fetch(path, {credentials: 'same-origin'}).then(r => r.text()).then(done);""",
        path,
    )


def range_text(r):
    """A range as the page writes it (JavaScript's number formatting of these values)."""
    num = lambda x: f"{x:g}"
    return f"{'(' if r['lo_open'] else '['}{num(r['lo'])}, {num(r['hi'])}]"


def pid_of(cmd_part, instance):
    """The pid of the process whose command line holds `cmd_part` and `--instance INSTANCE`."""
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        if (any(a.endswith(cmd_part.encode()) for a in argv[:1])
                and instance.encode() in argv):
            return int(pid)
    return None


def gains(d):
    st, a = fetch(d, f"/api/vehicle/{ARGS.vehicle}/gains/PID", "")
    if st != 200:
        fail(f"gains read: HTTP {st} {a}")
    return json.loads(a)


def main():
    global ARGS
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--vehicle", required=True)
    p.add_argument("--gcs", required=True, help="user:password of the commanding user")
    p.add_argument("--viewer", required=True, help="user:password of the viewer")
    p.add_argument("--shots", required=True)
    p.add_argument("--instance", required=True, help="the stack's iceoryx2 instance")
    p.add_argument("--chromium", default="/usr/bin/chromium")
    p.add_argument("--chromedriver", default="/usr/bin/chromedriver")
    ARGS = p.parse_args()
    gu, gp = ARGS.gcs.split(":", 1)
    vu, vp = ARGS.viewer.split(":", 1)

    d = browser()
    OPEN["gcs"] = d
    v = None
    try:
        # 0. no credentials: no session (the link has access control on)
        d.get(ARGS.url)
        d.find_element(By.ID, "connect").click()
        wait("the refusal of a login without credentials",
             lambda: "no session" in text(d, "login-error"))
        shot(d, "0-login-refused")

        # 1. the fleet, live
        login(d, gu, gp)
        open_vehicle(d)
        p0 = wait("a position shown", lambda: position(d))
        wait("the position updating", lambda: position(d) not in (None, p0))
        wait("the thrust and rate setpoints shown",
             lambda: "thrust setpoint" in text(d, "now") and "rate setpoint" in text(d, "now"))
        wait("the commands enabled for the gcs user",
             lambda: "commands enabled" in text(d, "role"))
        g0 = gains(d)
        for k, r in g0["ranges"].items():
            wait(f"{k}'s range beside its field",
                 lambda: text(d, f"range-{k}") == range_text(r))
        if text(d, "range-kp") != "(0, 1000]":
            fail(f"kp's range: {text(d, 'range-kp')!r}")
        time.sleep(1.0)  # a second of trail in the picture (not a wait on a condition)
        shot(d, "1-live")
        print(f"1. live: position {p0} -> {position(d)}; ranges shown for "
              f"{', '.join(f'{k} {range_text(r)}' for k, r in g0['ranges'].items())}")

        # 2. kp from the page
        before = gains(d)
        type_into(d.find_element(By.ID, "gain-kp"), "6")
        d.find_element(By.ID, "gapply").click()
        ans = wait("the applied answer", lambda: re.search(r"applied, version (\d+)", text(d, "gans")))
        if int(ans.group(1)) != before["version"] + 1:
            fail(f"version {ans.group(1)} after {before['version']}")
        wait("telemetry showing kp = 6",
             lambda: float(d.find_element(By.ID, "gain-kp").get_attribute("value")) == 6.0
             and text(d, "gver") == ans.group(1))
        after = gains(d)
        if after["gains"]["kp"] != 6.0:
            fail(f"the vehicle's kp is {after['gains']['kp']}")
        shot(d, "2-kp-applied")
        print(f"2. kp = 6 applied: version {before['version']} -> {after['version']}")

        # 3. an unstable gain: refused by the vehicle, beside the field; nothing changes
        type_into(d.find_element(By.ID, "gain-ki"), "1000")
        d.find_element(By.ID, "gapply").click()
        wait("the refusal", lambda: text(d, "gans").startswith("refused:"))
        if "ki" not in text(d, "note-ki"):
            fail(f"the refusal is not beside ki: {text(d, 'note-ki')!r}")
        g = gains(d)
        if g["version"] != after["version"] or g["gains"]["ki"] != after["gains"]["ki"]:
            fail(f"an unstable gain changed the vehicle: {g}")
        shot(d, "3-unstable-refused")
        print(f"3. ki = 1000: {text(d, 'gans')}")

        # 4. bad input from the page: the vehicle's reasons, nothing applied
        base = f"/api/vehicle/{ARGS.vehicle}/"
        for req, body, reason in [
            ("gains/PID/set", "kp=6", "not JSON"),
            ("gains/PID/set", '{"kq": 1}', "kq"),
            ("gains/PID/set", '{"kp": "NaN"}', "expected a number"),
            ("setpoint/trajectory", '{"kind": "circular", "radius_m": 80, "omega_rad_s": 0.05}', "geofence"),
            ("gains/PID/apply", '{"kp": 6}', "unknown request"),
        ]:
            st, a = fetch(d, base + req, body)
            ans = json.loads(a)
            if ans.get("ok") is not False or reason not in ans.get("error", ""):
                fail(f"{req} {body}: expected a refusal naming {reason!r}, got HTTP {st} {a}")
            print(f"4. {req} {body}: refused: {ans['error']}")
        if gains(d)["version"] != after["version"]:
            fail("bad input changed the vehicle")

        # 5. the viewer: commands disabled, a forged command unanswered, nothing applied
        v = browser()
        OPEN["viewer"] = v
        login(v, vu, vp)
        open_vehicle(v)
        wait("the viewer's page read-only", lambda: "read-only" in text(v, "role"), timeout=15)
        enabled = [b.get_attribute("id") for b in v.find_elements(By.CSS_SELECTOR, ".cmd") if b.is_enabled()]
        if enabled:
            fail(f"commands enabled on the viewer's page: {enabled}")
        shot(v, "5-viewer-read-only")
        st, a = fetch(v, base + "gains/PID/set", '{"kp": 7}')
        if st == 200 and json.loads(a).get("ok"):
            fail(f"the viewer's forged command was applied: {a}")
        g = gains(d)
        if g["version"] != after["version"] or g["gains"]["kp"] != 6.0:
            fail(f"the viewer's forged command changed the vehicle: {g}")
        print(f"5. viewer's forged kp = 7: HTTP {st}: {json.loads(a)['error']}")

        # 6. a flood from the viewer's page: past its budget (a burst of 20, then 10 a second)
        #    refused with 429 and counted; the gcs page still served. How many pass depends on
        #    how long the flood took, so the bound is computed from the time it took.
        n = 200
        before_stats = json.loads(fetch_get(v, "/api/stats"))
        flood = v.execute_async_script(
            """const [n, path, done] = arguments;
            const t0 = performance.now();
            const all = [];
            for (let i = 0; i < n; i++)
              all.push(fetch(path, {method: 'POST', body: '{}'}).then(r => r.status));
            Promise.all(all).then(codes => done([codes, performance.now() - t0]));""",
            n, f"/api/vehicle/{ARGS.vehicle}/nope",
        )
        codes, took_s = flood[0], flood[1] / 1000.0
        limited = sum(1 for c in codes if c == 429)
        passed = n - limited
        bound = 20 + 10 * took_s + 1
        if passed > bound:
            fail(f"a flood of {n} in {took_s:.2f} s: {passed} passed the budget (at most {bound:.0f})")
        if limited == 0:
            fail(f"a flood of {n} in {took_s:.2f} s: none refused")
        if any(c not in (400, 429) for c in codes):
            fail(f"a flood of unknown requests answered otherwise than 400 or 429: {sorted(set(codes))}")
        after_stats = json.loads(fetch_get(v, "/api/stats"))
        counted = after_stats["refused"]["rate"] - before_stats["refused"]["rate"]
        if counted != limited:
            fail(f"{limited} refused by the budget, {counted} counted")
        if gains(d)["version"] != after["version"]:
            fail("the flood changed the vehicle")
        print(f"6. flood: {limited} of {n} refused (429, counted) in {took_s:.2f} s, {passed} passed"
              f" (at most {bound:.0f}); the gcs page still answered")

        # 7. the vehicle's link lost and back
        row_link = f"#fleet tr[data-vehicle='{ARGS.vehicle}'] td:nth-child(5)"
        link_cell = lambda: d.find_element(By.CSS_SELECTOR, row_link).text
        gl = pid_of("/ground_link", ARGS.instance)
        if gl is None:
            fail(f"no ground_link process of instance {ARGS.instance}")
        wait("the row live", lambda: link_cell() == "live")
        g_before = gains(d)
        # Stopped first (a link that goes silent, as a radio does), then killed: the page must
        # say so while nothing arrives, and reconnect once a ground link listens again.
        os.kill(gl, signal.SIGSTOP)
        wait("the row showing the link lost", lambda: link_cell().endswith("s ago"), timeout=20)
        shot(d, "7-link-lost")
        lost = link_cell()
        os.kill(gl, signal.SIGKILL)
        wait("the ground link restarted", lambda: pid_of("/ground_link", ARGS.instance) not in (None, gl),
             timeout=30)
        wait("the row live again", lambda: link_cell() == "live", timeout=60)
        p1 = wait("a position", lambda: position(d))
        wait("the position updating again", lambda: position(d) not in (None, p1))
        g = gains(d)
        if not g.get("ok"):
            fail(f"a gains read after the reconnect: {g}")
        # The restarted ground link learns the gains flown from position_control's answers
        # (the topic's history), not from the deployment's defaults.
        if g["version"] != g_before["version"] or g["gains"] != g_before["gains"]:
            fail(f"the restarted ground link's gains {g} are not the flown {g_before}")
        shot(d, "7-link-back")
        print(f"7. ground link killed: the row showed {lost!r}; restarted, live again "
              f"(gains read answered, version {g['version']})")

        # 8. law switch and land, from the page
        Select(d.find_element(By.ID, "law")).select_by_value("SM")
        d.find_element(By.ID, "lawset").click()
        wait("the switch answered", lambda: "law SM: done" in text(d, "cans"))
        row = f"#fleet tr[data-vehicle='{ARGS.vehicle}'] td:nth-child(2)"
        wait("the fleet showing SM", lambda: d.find_element(By.CSS_SELECTOR, row).text == "SM")
        shot(d, "8-law-SM")
        # PX4's arm takes a confirmation click; this stack flies no PX4, so the vehicle refuses
        arm = d.find_element(By.ID, "arm")
        arm.click()
        wait("the arm button asking for confirmation", lambda: arm.text == "confirm arm?")
        if "arm" in text(d, "cans"):
            fail(f"arm was sent before its confirmation: {text(d, 'cans')}")
        arm.click()
        wait("arm answered", lambda: "arm: refused" in text(d, "cans"))
        if "no MAVLink bridge" not in text(d, "cans"):
            fail(f"arm on a stack without PX4: {text(d, 'cans')}")
        print(f"8. arm, confirmed: {text(d, 'cans')}")
        alt0 = -position(d)[2]
        d.find_element(By.ID, "land").click()
        wait("the land answered", lambda: "land: done" in text(d, "cans"))
        wait("the vehicle coming down", lambda: -position(d)[2] < min(0.5, alt0 - 0.5), timeout=60)
        shot(d, "9-landing")
        print(f"8. SM, then land: altitude {alt0:.2f} -> {-position(d)[2]:.2f} m")

        # 9. the session ended elsewhere (a logout from another tab of the same browser): the
        #    page says so and asks for a login, instead of retrying for ever
        st, a = fetch(d, "/api/logout", "")
        if st != 200:
            fail(f"logout: HTTP {st} {a}")
        wait("the page asking for a login again",
             lambda: text(d, "link") == "logged out"
             and d.find_element(By.ID, "login").is_displayed()
             and "session ended" in text(d, "login-error"), timeout=30)
        shot(d, "10-logged-out")
        print(f"9. logged out in another tab: the page says {text(d, 'login-error')!r}")
    finally:
        d.quit()
        if v is not None:
            v.quit()
    print("all checks passed")


if __name__ == "__main__":
    main()
