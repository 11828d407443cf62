"""`gcs web` over HTTPS, checked with Python's own TLS client (the standard library's ssl,
verifying the certificate against the CA given): the page and a login as the `gcs` user work
over HTTPS with the CA; the session cookie is Secure and HttpOnly; the vehicle answers a gains
read through it (gcs web's own link to the vehicle is TLS too); past `--max-pages 2` a third
page's login is refused naming the cap (counted) and succeeds once a page logged out; without
the CA the certificate
is not trusted; plain HTTP to the port gets no page. Run by services/ground_link/tests/web.rs;
exits non-zero naming the first check that failed."""

import argparse
import http.client
import json
import ssl
import sys
import time


def fail(what):
    print(f"FAILED: {what}", file=sys.stderr)
    sys.exit(1)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--ca", required=True)
    p.add_argument("--gcs", required=True, help="user:password")
    a = p.parse_args()
    user, password = a.gcs.split(":", 1)

    ctx = ssl.create_default_context(cafile=a.ca)
    c = http.client.HTTPSConnection("localhost", a.port, context=ctx, timeout=10)
    c.request("GET", "/")
    r = c.getresponse()
    page = r.read().decode()
    if r.status != 200 or "quadstack ground station" not in page:
        fail(f"GET / over HTTPS: {r.status}")
    print(f"page over HTTPS: {r.status}, TLS {c.sock.version()}")

    # The vehicle's stack may still be starting: the login is retried for up to 60 s.
    end = time.monotonic() + 60
    while True:
        c.request("POST", "/api/login", json.dumps({"user": user, "password": password}))
        r = c.getresponse()
        body = json.loads(r.read())
        cookie = r.getheader("Set-Cookie") or ""
        if body.get("ok"):
            break
        if time.monotonic() > end:
            fail(f"login over HTTPS: {body}")
        time.sleep(0.5)
    for flag in ["Secure", "HttpOnly", "SameSite=Strict"]:
        if flag not in cookie:
            fail(f"the session cookie lacks {flag}: {cookie}")
    session = cookie.split(";", 1)[0]
    c.request("POST", "/api/vehicle/t1/gains/PID", "", {"Cookie": session})
    r = c.getresponse()
    g = json.loads(r.read())
    if not g.get("ok") or "kp" not in g.get("gains", {}):
        fail(f"a gains read through HTTPS and the TLS ground link: {g}")
    print(f"login and a gains read over HTTPS: kp = {g['gains']['kp']}, cookie flags Secure HttpOnly")

    # The page cap (this gcs web: --max-pages 2): a second page logs in, a third is refused
    # naming the cap, and logs in once a page logged out.
    def login(conn):
        conn.request("POST", "/api/login", json.dumps({"user": user, "password": password}))
        r = conn.getresponse()
        return r.status, json.loads(r.read()), (r.getheader("Set-Cookie") or "").split(";", 1)[0]
    second = http.client.HTTPSConnection("localhost", a.port, context=ctx, timeout=10)
    st, body, cookie2 = login(second)
    if st != 200 or not body.get("ok"):
        fail(f"a second page's login: {st} {body}")
    third = http.client.HTTPSConnection("localhost", a.port, context=ctx, timeout=10)
    st, body, _ = login(third)
    if st != 503 or "--max-pages 2" not in body.get("error", ""):
        fail(f"a third page past --max-pages 2: {st} {body}")
    print(f"a third page past the cap: {st}: {body['error']}")
    second.request("POST", "/api/logout", "", {"Cookie": cookie2})
    r = second.getresponse()
    r.read()
    if r.status != 200:
        fail(f"logout: {r.status}")
    st, body, _ = login(third)
    if st != 200 or not body.get("ok"):
        fail(f"the third page once one logged out: {st} {body}")
    c.request("GET", "/api/stats", headers={"Cookie": session})
    r = c.getresponse()
    stats = json.loads(r.read())
    if stats["logins_over_cap"] != 1 or stats["pages"] != 2:
        fail(f"the cap's refusal counted: {stats}")
    print(f"logged out one: the third page logged in; stats: {stats['pages']} pages, "
          f"{stats['logins_over_cap']} login over the cap")

    try:
        u = http.client.HTTPSConnection("localhost", a.port, context=ssl.create_default_context(), timeout=10)
        u.request("GET", "/")
        u.getresponse()
        fail("the certificate was trusted without the CA")
    except ssl.SSLCertVerificationError as e:
        print(f"without the CA: refused ({e.verify_message})")

    try:
        h = http.client.HTTPConnection("localhost", a.port, timeout=10)
        h.request("GET", "/")
        r = h.getresponse()
        if "quadstack ground station" in r.read().decode(errors="replace"):
            fail("plain HTTP got the page")
        print(f"plain HTTP: no page (HTTP {r.status})")
    except (http.client.HTTPException, OSError) as e:
        print(f"plain HTTP: no page ({type(e).__name__})")
    print("all checks passed")


if __name__ == "__main__":
    main()
