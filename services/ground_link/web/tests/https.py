"""`gcs web` over HTTPS, checked with Python's own TLS client (the standard library's ssl,
verifying the certificate against the CA given): the page and a login as the `gcs` user work
over HTTPS with the CA; the session cookie is Secure and HttpOnly; the vehicle answers a gains
read through it (gcs web's own link to the vehicle is TLS too); without the CA the certificate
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
