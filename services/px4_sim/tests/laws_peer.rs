//! quadstack's laws through PX4 on the built-in plant (`px4_sim --law`) against an independent
//! stand-in PX4: `peers/autopilot.py`, written with pymavlink (PyPI), the HIL client on TCP and
//! the autopilot on the offboard UDP link at once, with a rate loop of a known dead time and
//! lag. `.ci/run` makes the venv and sets QUADSTACK_PYTHON; without it these tests do nothing
//! and say so on the process's stderr (`NOT RUN: <test>: ...`, which `.ci/run` fails on).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "../../peer_test.rs"]
mod common;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn python(test: &str) -> Option<PathBuf> {
    common::python(test, "the pymavlink stand-in autopilot")
}

fn quadstack() -> PathBuf {
    // target/release/deps/laws_peer-… → target/release/quadstack (the workspace build makes it).
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().join("quadstack")
}

fn free_udp() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The simulator and the stand-in, killed and reaped on drop.
struct Run {
    children: Vec<Child>,
    dir: PathBuf,
    log: PathBuf,
    report: PathBuf,
}

impl Drop for Run {
    fn drop(&mut self) {
        common::stop_and_reap(&mut self.children);
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Run {
    /// A hover of `duration_s` flown by `law` through the stand-in (rate loop `delay_s`,
    /// `tau_s`), with px4_sim's `extra` arguments (`{dir}` is the run's directory); both
    /// waited for (with a deadline).
    fn fly(
        py: &PathBuf,
        tag: &str,
        law: &str,
        duration_s: f64,
        (delay_s, tau_s): (f64, f64),
        extra: &[&str],
    ) -> Self {
        let dir = std::env::temp_dir().join(format!("qs-laws-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let scenario = dir.join("hover.toml");
        std::fs::write(
            &scenario,
            format!("name = \"hover-{tag}\"\nvehicle = \"iris\"\nlaw = \"PID\"\nduration_s = {duration_s}\nmass_estimate_ratio = 0.9\ntrajectory = {{ kind = \"hover\", altitude_m = 2.0 }}\n"),
        )
        .unwrap();
        let (hil, ob) = (common::free_tcp_port(), free_udp());
        let log = dir.join("px4_sim.log");
        let report = dir.join("autopilot.json");
        let sim = Command::new(env!("CARGO_BIN_EXE_px4_sim"))
            .arg("--scenario")
            .arg(&scenario)
            .arg("--listen")
            .arg(format!("127.0.0.1:{hil}"))
            .arg("--offboard")
            .arg(format!("udpin:127.0.0.1:{ob}"))
            .arg("--law")
            .arg(law)
            .arg("--timeout-s")
            .arg("20")
            .arg("--result")
            .arg(dir.join("result.bin"))
            .args(
                extra
                    .iter()
                    .map(|a| a.replace("{dir}", &dir.to_string_lossy())),
            )
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut run = Run {
            children: vec![sim],
            dir,
            log,
            report,
        };
        common::wait_log(
            &run.log,
            "px4_sim",
            "listening on tcp",
            Duration::from_secs(20),
        );
        let pilot = Command::new(py)
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/peers/autopilot.py"
            ))
            .arg("--hil-port")
            .arg(hil.to_string())
            .arg("--offboard-port")
            .arg(ob.to_string())
            .arg("--report")
            .arg(&run.report)
            .arg("--delay")
            .arg(delay_s.to_string())
            .arg("--tau")
            .arg(tau_s.to_string())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        run.children.push(pilot);
        // The simulator ends with the flight (PX4 disarmed after the landing); the stand-in
        // when the simulator closes the link.
        let end = Instant::now() + Duration::from_secs(120);
        for i in 0..2 {
            loop {
                if run.children[i].try_wait().unwrap().is_some() {
                    break;
                }
                assert!(
                    Instant::now() < end,
                    "the flight did not end within 120 s:\n{}",
                    run.log()
                );
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        run
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn report(&self) -> Value {
        let text = std::fs::read_to_string(&self.report)
            .unwrap_or_else(|e| panic!("no stand-in report ({e}); px4_sim:\n{}", self.log()));
        serde_json::from_str(&text).unwrap()
    }

    fn outcome(&self) -> flight::judge::FlightOutcome {
        let bytes = std::fs::read(self.dir.join("result.bin"))
            .unwrap_or_else(|e| panic!("no result ({e}):\n{}", self.log()));
        shared_types::wire::decode(&bytes).unwrap()
    }
}

#[test]
fn a_law_flies_the_plant_through_a_stand_in_px4s_rate_loop_with_body_rates_and_thrust() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python(
        "a_law_flies_the_plant_through_a_stand_in_px4s_rate_loop_with_body_rates_and_thrust",
    ) else {
        return;
    };
    let run = Run::fly(&py, "ism", "ISM", 15.0, (0.03, 0.04), &[]);
    let log = run.log();
    let o = run.outcome();
    let r = run.report();
    // The gains and k3 derived for the vehicle file's identified loop, not the shipped ones.
    assert!(
        log.contains("ISM through PX4's rate loop") && log.contains("the gains derived for it"),
        "{log}"
    );
    // Armed in offboard, the judged 15 s flown to the end, PX4 asked to land and disarmed.
    assert!(
        o.completed && o.ended_early.is_none(),
        "{:?}\n{log}",
        o.ended_early
    );
    assert!((o.flown_s - 15.0).abs() < 0.05, "flown {} s", o.flown_s);
    assert!(r["disarmed_at"].as_f64().is_some(), "{}", brief(&r));
    // Body rates and thrust only (the attitude ignored: type mask 128), at most one per
    // estimate of the 100 Hz stream while PX4 flies them (in offboard, armed: until the
    // landing), and never a gap PX4 would leave offboard for (COM_OF_LOSS_T, 1 s): under 0.5 s.
    // How close to one per estimate the stream comes is timing (a loaded machine coalesces
    // estimates: the newest wins), which the benchmarks measure, not this test.
    let brief = brief(&r);
    assert_eq!(r["type_masks"], serde_json::json!([128]), "{brief}");
    let flying_s = f(&r, "land_at") - f(&r, "offboard_at");
    let flying = f(&r, "setpoints_flying");
    assert!(
        flying > 2.0 * flying_s && flying <= 1.05 * 100.0 * flying_s,
        "{flying} setpoints in {flying_s} s of offboard flight: {brief}"
    );
    let gap = f(&r, "setpoint_max_gap_s");
    assert!(gap < 0.5, "a {gap} s gap in the setpoint stream: {brief}");
    // The thrust PX4 is sent in a steady hover: the plant's own hover output through the
    // motor map (0.70 for the Iris), whatever the law's mass error (0.9) — any flight that
    // hovers must send it; what maps the law's Newtons there is unit-tested in px4_link.
    let hover: Vec<f64> = r["hover_u"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(hover.len() > 500, "{} hovering samples", hover.len());
    let mean = hover.iter().sum::<f64>() / hover.len() as f64;
    assert!((mean - 0.70).abs() < 0.03, "hover thrust {mean}");
    // It tracks: every axis within a few centimetres on PX4's (here: the truth's) estimate.
    let m = &o.result.metrics;
    for (axis, a) in [("x", &m.x), ("y", &m.y), ("z", &m.z)] {
        assert!(a.mae < 0.05 && a.max < 0.2, "{axis}: {a:?}\n{log}");
    }
    assert!(!o.result.diverged);
}

#[test]
fn on_the_attitude_interface_px4s_attitude_loop_flies_the_laws_thrust_axis() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) =
        python("on_the_attitude_interface_px4s_attitude_loop_flies_the_laws_thrust_axis")
    else {
        return;
    };
    let run = Run::fly(
        &py,
        "att",
        "STSM",
        15.0,
        (0.03, 0.04),
        &["--interface", "attitude"],
    );
    let log = run.log();
    let o = run.outcome();
    let r = run.report();
    let brief = brief(&r);
    // Said: the rule book's margins are the rate interface's.
    assert!(
        log.contains("the attitude interface: PX4's attitude loop closes the inner loop"),
        "{log}"
    );
    assert!(o.completed, "{:?}\n{log}", o.ended_early);
    // Every setpoint of the flight an attitude (body rates ignored: mask 7), none a rate one
    // once they flow (the bridge's own idle stream, mask 128, runs until it hears the flight
    // start: it may overlap PX4's arming by a setpoint or two).
    let flying = f(&r, "setpoints_flying");
    let attitude = f(&r, "attitude_setpoints_flying");
    assert!(attitude > 1000.0 && attitude >= flying - 5.0, "{brief}");
    assert!(r.get("rates_after_attitude").is_none(), "{brief}");
    assert_eq!(r["type_masks"], serde_json::json!([128, 7]), "{brief}");
    // The stand-in's attitude loop tracks the law's thrust axis: within centimetres.
    let m = &o.result.metrics;
    for (axis, a) in [("x", &m.x), ("y", &m.y), ("z", &m.z)] {
        assert!(a.mae < 0.05 && a.max < 0.2, "{axis}: {a:?}\n{log}");
    }
}

/// The stand-in's report without its per-sample series.
fn brief(r: &Value) -> String {
    let mut r = r.clone();
    if let Some(o) = r.as_object_mut() {
        o.remove("hover_u");
    }
    r.to_string()
}

fn f(r: &Value, key: &str) -> f64 {
    r[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` missing: {}", brief(r)))
}

/// Dead time and time constant of `axis` as `quadstack px4 identify` prints them [s].
fn fitted(report: &str, axis: &str) -> (f64, f64) {
    let row = report
        .lines()
        .find(|l| l.starts_with(&format!("| {axis} |")))
        .unwrap_or_else(|| panic!("no {axis} row:\n{report}"));
    let cells: Vec<f64> = row
        .split('|')
        .filter_map(|c| c.trim().parse().ok())
        .collect();
    (cells[0] * 1e-3, cells[1] * 1e-3)
}

#[test]
fn the_identification_manoeuvre_tells_a_dead_time_from_a_lag() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(py) = python("the_identification_manoeuvre_tells_a_dead_time_from_a_lag") else {
        return;
    };
    // Two stand-in loops of the same sum (90 ms) split differently, flown with the manoeuvre
    // (PID, k3 = 4 as the identification of the vehicle file's loop was flown).
    let mut fits = Vec::new();
    for (tag, (d, tau)) in [("short", (0.02, 0.07)), ("long", (0.06, 0.03))] {
        let run = Run::fly(
            &py,
            tag,
            "PID",
            40.0,
            (d, tau),
            &["--k3", "4", "--excite", "0.5", "--record", "{dir}/rec.mcap"],
        );
        let rec = run.dir.join("rec.mcap");
        let out = Command::new(quadstack())
            .arg("px4")
            .arg("identify")
            .arg(&rec)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{text}{}\n{}",
            String::from_utf8_lossy(&out.stderr),
            run.log()
        );
        // A recording of PX4 SITL on the plant names its section so.
        assert!(text.contains("[px4_sitl_rate_loop]"), "{text}");
        for axis in ["roll", "pitch"] {
            let (fd, ft) = fitted(&text, axis);
            // The loop the chain sees is the stand-in's with what lies around it (the
            // estimate's age, up to one HIL state period of 20 ms; the chain's 10 ms step; the
            // motors' 12.5-25 ms lag), fitted as one dead time and one lag: the dead time at
            // least the stand-in's, the sum within -15/+40 ms of its sum (flown: 6-13 ms more
            // dead time, 8-16 ms less lag, the sum 2-4 ms short).
            assert!(
                fd >= d - 0.005 && fd + ft >= d + tau - 0.015 && fd + ft <= d + tau + 0.04,
                "{tag} {axis}: fitted {fd} + {ft} s for {d} + {tau} s\n{text}"
            );
            fits.push((tag, axis, fd, ft));
        }
    }
    // The 40 ms longer dead time is seen as such, not as lag (flown: 33-36 ms longer, the lag
    // 32-36 ms shorter).
    for axis in ["roll", "pitch"] {
        let f = |t: &str| {
            fits.iter()
                .find(|(tag, a, _, _)| *tag == t && *a == axis)
                .map(|(_, _, d, tau)| (*d, *tau))
                .unwrap()
        };
        let (short, long) = (f("short"), f("long"));
        assert!(
            long.0 - short.0 > 0.025 && short.1 - long.1 > 0.015,
            "{axis}: short {short:?}, long {long:?}"
        );
    }
}

/// `vehicle` (a file of configs/vehicles) with its identified rate loop's roll and pitch made
/// 300 ms dead time and 600 ms lag: a loop in which no slower design of IBS keeps the margins
/// (at 120 + 250 ms IBS was refused only for the cross term of eq. 62 at 0.1; with the weight
/// derived for the loop, flight::identify::cross_term_for, it has gains there).
fn slow_loop_vehicle(vehicle: &str) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs/vehicles")
        .join(format!("{vehicle}.toml"));
    let text: String = std::fs::read_to_string(src)
        .unwrap()
        .lines()
        .map(|l| {
            if l.starts_with("roll =") || l.starts_with("pitch =") {
                let axis = l.split(' ').next().unwrap();
                format!("{axis} = {{ delay_s = 0.3, tau_s = 0.6 }}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let dir = std::env::temp_dir().join(format!("quadstack-slow-loop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{vehicle}-slow.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_law_without_an_identified_loop_or_margins_is_refused_before_flying() {
    // No stand-in needed: refused while setting up, naming what is missing.
    let refused = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_px4_sim"))
            .args(["--matrix", "hover:calm", "--listen", "127.0.0.1:0"])
            .args(["--offboard", "udpin:127.0.0.1:0"])
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // The thesis's vehicle file identifies no PX4 SITL loop: no gains derived, none guessed.
    let e = refused(&["--vehicle", "thesis", "--law", "PID"]);
    assert!(e.contains("no [px4_sitl_rate_loop]"), "{e}");
    // IBS keeps no margins at any slower time scale through a loop of 300 + 600 ms.
    let slow = slow_loop_vehicle("iris");
    let e = refused(&["--vehicle", slow.to_str().unwrap(), "--law", "IBS"]);
    assert!(
        e.contains("no gains of IBS keep the rule book's margins"),
        "{e}"
    );
    let e = refused(&["--vehicle", "iris", "--law", "XYZ"]);
    assert!(e.contains("--law") && e.contains("XYZ"), "{e}");
    let e = refused(&["--vehicle", "iris", "--law", "PID", "--k3=-1"]);
    assert!(e.contains("--k3 -1"), "{e}");
    let e = refused(&[
        "--vehicle",
        "iris",
        "--law",
        "PID",
        "--record",
        "/tmp/x.mcap",
        "--excite",
        "5",
    ]);
    assert!(e.contains("--excite 5"), "{e}");
}

#[test]
fn a_sih_flight_refuses_bad_input_before_starting_px4() {
    let sih =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/vehicles/px4-sih-quadx.toml");
    let px4 = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml"); // never started
    let refused = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_px4_sim"))
            .args(["--sih", "--matrix", "hover:calm", "--vehicle"])
            .arg(&sih)
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        let e = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(
            !e.contains("PX4 SITL started"),
            "{args:?}: PX4 was started: {e}"
        );
        e
    };
    // SIH needs PX4's binary and the offboard link; it has no HIL port or clock of ours.
    let e = refused(&["--offboard", "udpin:127.0.0.1:0"]);
    assert!(e.contains("--px4"), "{e}");
    let px4 = px4.to_str().unwrap();
    let e = refused(&[
        "--px4",
        px4,
        "--offboard",
        "udpin:127.0.0.1:0",
        "--realtime",
    ]);
    assert!(e.contains("--realtime"), "{e}");
    let e = refused(&[
        "--px4",
        px4,
        "--offboard",
        "udpin:127.0.0.1:0",
        "--duration-s",
        "0",
    ]);
    assert!(e.contains("--duration-s 0"), "{e}");
    // The SIH quad's loop is its [px4_rate_loop]: IBS keeps no margins in one of 300 + 600 ms.
    let slow = slow_loop_vehicle("px4-sih-quadx");
    let e = Command::new(env!("CARGO_BIN_EXE_px4_sim"))
        .args(["--sih", "--matrix", "hover:calm", "--vehicle"])
        .arg(&slow)
        .args([
            "--px4",
            px4,
            "--offboard",
            "udpin:127.0.0.1:0",
            "--law",
            "IBS",
        ])
        .output()
        .unwrap();
    assert!(!e.status.success(), "IBS in a slow loop accepted");
    let e = String::from_utf8_lossy(&e.stderr).into_owned();
    assert!(!e.contains("PX4 SITL started"), "PX4 was started: {e}");
    assert!(
        e.contains("no gains of IBS keep the rule book's margins"),
        "{e}"
    );
    // A vehicle file without the PX4's loop: nothing derived, nothing guessed.
    let e = Command::new(env!("CARGO_BIN_EXE_px4_sim"))
        .args([
            "--sih",
            "--matrix",
            "hover:calm",
            "--vehicle",
            "thesis",
            "--px4",
            px4,
        ])
        .args(["--offboard", "udpin:127.0.0.1:0", "--law", "PID"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(
        !e.status.success() && err.contains("no [px4_rate_loop]"),
        "{err}"
    );
}
