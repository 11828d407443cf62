//! `quadstack report`: the HTML report from a compare folder, a compare JSON and a recorded
//! flight, opened in headless Chromium (Debian's `chromium`, installed by `.ci/run`): a
//! screenshot that is not blank and every image decoded. Bad input is refused with the
//! reason and writes nothing.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_quadstack"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadstack-report-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(c: &mut Command) -> String {
    let o = c.output().unwrap();
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn chromium() -> Option<PathBuf> {
    ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.is_file())
}

/// Chromium headless as the machine's probe starts it (no network, a fresh profile).
fn headless(chrome: &Path, profile: &Path) -> Command {
    let mut c = Command::new(chrome);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}

/// Share of pixels of a PNG screenshot that are not (near) white.
fn inked(png_file: &Path) -> f64 {
    let decoder = png::Decoder::new(std::fs::File::open(png_file).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let px = info.color_type.samples();
    let data = &buf[..info.buffer_size()];
    let ink = data
        .chunks(px)
        .filter(|p| p.iter().take(3).any(|c| *c < 200))
        .count();
    ink as f64 / (data.len() / px) as f64
}

fn open_in_chromium(html: &Path, images: usize) {
    let Some(chrome) = chromium() else {
        eprintln!("chromium is not installed: the report was not opened in a browser (.ci/run installs it)");
        return;
    };
    let dir = html.parent().unwrap();
    let shot = dir.join("shot.png");
    let url = format!("file://{}", html.display());
    let o = headless(&chrome, &dir.join("profile-shot"))
        .arg("--window-size=1200,1600")
        .arg(format!("--screenshot={}", shot.display()))
        .arg(&url)
        .output()
        .unwrap();
    assert!(
        shot.is_file(),
        "no screenshot: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let ink = inked(&shot);
    assert!(
        ink > 0.02,
        "the screenshot is blank ({:.4} of it inked)",
        ink
    );
    let o = headless(&chrome, &dir.join("profile-dom"))
        .arg("--virtual-time-budget=10000")
        .arg("--dump-dom")
        .arg(&url)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&o.stdout);
    let want = format!("data-images=\"{images}/{images}\"");
    assert!(
        dom.contains(&want),
        "not every image loaded (want {want}): {}",
        dom.split("<body")
            .nth(1)
            .unwrap_or("")
            .chars()
            .take(200)
            .collect::<String>()
    );
}

#[test]
fn a_compare_folder_becomes_a_report_that_chromium_renders() {
    let d = tmp("compare");
    let out = d.join("out");
    run(bin()
        .args([
            "compare",
            "--laws",
            "PID,ABS",
            "--trajectories",
            "hover",
            "--conditions",
            "calm,mass-step",
            "--out",
        ])
        .arg(&out));
    let rep = d.join("report");
    let said = run(bin().arg("report").arg(&out).arg("--out").arg(&rep));
    let html = rep.join("report.html");
    assert!(said.contains("report.html"), "{said}");
    let text = std::fs::read_to_string(&html).unwrap();
    for want in [
        "Table II",
        "HOLDS",
        "Position error per axis",
        "Fig. 8",
        "Path against the reference from above",
        "3-D",
        "Chattering",
    ] {
        assert!(text.contains(want), "the report lacks {want}");
    }
    // Per group (hover calm, hover mass-step): errors, actuation, path, 3-D; the mass step's
    // Fig. 8; the chattering bars.
    let images = text.matches("<img ").count();
    assert_eq!(images, 2 * 4 + 1 + 1);
    assert_eq!(text.matches("data:image/png;base64,").count(), images);
    open_in_chromium(&html, images);
}

#[test]
fn a_recorded_flight_becomes_a_report() {
    let d = tmp("flight");
    let sc = d.join("s.toml");
    std::fs::write(
        &sc,
        "vehicle = \"iris\"\nlaw = \"SM\"\nduration_s = 6.0\ntrajectory = { kind = \"circular\", radius_m = 1.0, omega_rad_s = 0.5, altitude_m = 2.0 }\n",
    )
    .unwrap();
    let log = d.join("f.mcap");
    run(bin()
        .args(["sim", "--scenario"])
        .arg(&sc)
        .arg("--record")
        .arg(&log));
    let rep = d.join("report");
    run(bin().arg("report").arg(&log).arg("--out").arg(&rep));
    let html = rep.join("report.html");
    let text = std::fs::read_to_string(&html).unwrap();
    assert!(text.contains("Judged again from the log"), "{text:.300}");
    assert!(text.contains(">SM<"), "the flight's law");
    assert_eq!(text.matches("<img ").count(), 4);
    open_in_chromium(&html, 4);
}

/// `chaos --out`: every case recorded and the campaign one report, each case's figure on the
/// flight's time axis; `report` writes it again from the folder, and a case whose recording is
/// gone is reported as such while the others still have their figure.
#[test]
fn a_chaos_campaign_becomes_a_report_with_each_case_on_the_time_axis() {
    let d = tmp("chaos");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let campaign = d.join("c.toml");
    std::fs::write(
        &campaign,
        format!(
            "deployment = \"{}\"\nduration_s = 6.0\n\
             [[cases]]\nkind = \"kill\"\nprocess = \"position_control\"\nat_s = 3.0\n\
             [[cases]]\nkind = \"stop\"\nprocess = \"attitude_control\"\nat_s = 3.0\nduration_s = 0.3\n",
            root.join("configs/chaos/stack-lockstep.toml").display()
        ),
    )
    .unwrap();
    let out = d.join("out");
    run(bin()
        .args(["chaos", "--campaign"])
        .arg(&campaign)
        .arg("--out")
        .arg(&out));
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(out.join("chaos.json")).unwrap()).unwrap();
    assert_eq!(cases.len(), 2);
    for (i, c) in cases.iter().enumerate() {
        let rec = format!("cases/case-{i:02}.mcap");
        assert_eq!(c["recording"], rec.as_str(), "{c}");
        assert!(out.join(&rec).is_file(), "{rec} missing");
    }
    assert_eq!(cases[1]["fault_duration_s"], 0.3);
    let html = out.join("report.html");
    let text = std::fs::read_to_string(&html).unwrap();
    for want in [
        "case 0: kill position_control",
        "case 1: stop attitude_control 0.3 s",
        "control back [s]",
    ] {
        assert!(text.contains(want), "{want} not in the report");
    }
    assert_eq!(text.matches("data:image/png;base64,").count(), 2);
    open_in_chromium(&html, 2);
    // Again from the folder, one recording gone.
    std::fs::remove_file(out.join("cases/case-01.mcap")).unwrap();
    let again = d.join("again");
    run(bin().arg("report").arg(&out).arg("--out").arg(&again));
    let text = std::fs::read_to_string(again.join("report.html")).unwrap();
    assert_eq!(text.matches("data:image/png;base64,").count(), 1);
    assert!(
        text.contains("No figure:") && text.contains("case-01.mcap"),
        "the missing recording is not reported"
    );
}

#[test]
fn bad_inputs_are_refused_with_the_reason_and_nothing_is_written() {
    let d = tmp("bad");
    let text = d.join("notes.txt");
    std::fs::write(&text, "hello").unwrap();
    let json = d.join("other.json");
    std::fs::write(&json, "{\"name\": 1}").unwrap();
    let cut = d.join("cut.json");
    std::fs::write(&cut, "{\"runs\": [").unwrap();
    let mcap = d.join("cut.mcap");
    std::fs::write(&mcap, b"\x89MCAP0\r\n\x01\x02").unwrap();
    let folder = d.join("empty");
    std::fs::create_dir_all(&folder).unwrap();
    let chaos = d.join("chaos");
    std::fs::create_dir_all(&chaos).unwrap();
    std::fs::write(chaos.join("chaos.json"), "{\"cases\": 1}").unwrap();
    for (input, why) in [
        (&text, "neither a compare JSON"),
        (&json, "no `runs`"),
        (&cut, "not JSON"),
        (&mcap, "truncated"),
        (&folder, "without results.json"),
        (&chaos, "not a chaos result"),
        (&d.join("absent.json"), "cannot read"),
    ] {
        let out = d.join("out");
        let o = bin()
            .arg("report")
            .arg(input)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{} was taken", input.display());
        assert!(err.contains(why), "{}: {err}", input.display());
        assert!(err.contains(&input.display().to_string()), "{err}");
        assert!(!out.exists(), "{} wrote something", input.display());
    }
}
