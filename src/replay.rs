//! `quadstack plant-replay`: the bare plant driven open-loop by a CSV of thrust and torques,
//! for system identification and for checking the plant against other models.
//!
//! Input `t,T,tau_x,tau_y,tau_z` (s, N, N m body FRD); each row holds until the next; time
//! strictly increasing, every value finite (refused with the line number otherwise). The plant
//! starts at rest at the origin, level, with the rotors spinning steadily at the first row's
//! command, and runs until the last row's time (or `duration`). Output, one row per plant step:
//! `t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz` (NED position and inertial velocity, body-to-NED
//! quaternion, FRD body rates).

use std::io::{BufRead, Write};
use std::path::Path;

use hil_bridge::{Command, Plant, PlantOptions, Wind};
use nalgebra::Vector3;
use vehicle::Vehicle;

/// One command row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputRow {
    pub t: f64,
    pub cmd: Command,
}

/// Why the inputs cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{file}: {error}")]
    Io { file: String, error: std::io::Error },
    #[error("{file}:{line}: {reason}")]
    Line {
        file: String,
        line: usize,
        reason: String,
    },
    #[error("{file}: no input rows")]
    Empty { file: String },
}

const HEADER: [&str; 5] = ["t", "T", "tau_x", "tau_y", "tau_z"];

/// Parse the input CSV.
pub fn read_inputs(path: &Path) -> Result<Vec<InputRow>, ReplayError> {
    let file = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|error| ReplayError::Io {
        file: file.clone(),
        error,
    })?;
    parse_inputs(std::io::BufReader::new(f), &file)
}

/// Parse input rows from any reader; `file` names it in errors.
pub fn parse_inputs(r: impl BufRead, file: &str) -> Result<Vec<InputRow>, ReplayError> {
    let err = |line: usize, reason: String| ReplayError::Line {
        file: file.to_string(),
        line,
        reason,
    };
    let mut rows: Vec<InputRow> = Vec::new();
    let mut header_seen = false;
    for (i, line) in r.lines().enumerate() {
        let n = i + 1;
        let line = line.map_err(|error| ReplayError::Io {
            file: file.to_string(),
            error,
        })?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(|c| c.trim()).collect();
        if !header_seen {
            header_seen = true;
            if cells != HEADER {
                return Err(err(
                    n,
                    format!("header must be `{}`, got `{line}`", HEADER.join(",")),
                ));
            }
            continue;
        }
        if cells.len() != 5 {
            return Err(err(
                n,
                format!(
                    "expected 5 columns ({}), got {}",
                    HEADER.join(","),
                    cells.len()
                ),
            ));
        }
        let mut v = [0.0; 5];
        for (k, c) in cells.iter().enumerate() {
            let x: f64 = c
                .parse()
                .map_err(|_| err(n, format!("{}: not a number: `{c}`", HEADER[k])))?;
            if !x.is_finite() {
                return Err(err(n, format!("{}: must be finite, got {c}", HEADER[k])));
            }
            v[k] = x;
        }
        if v[0] < 0.0 {
            return Err(err(n, format!("t: must be >= 0, got {}", v[0])));
        }
        if let Some(prev) = rows.last() {
            if v[0] <= prev.t {
                return Err(err(
                    n,
                    format!("t: time must increase, got {} after {}", v[0], prev.t),
                ));
            }
        }
        if v[1] < 0.0 {
            return Err(err(n, format!("T: thrust must be >= 0, got {}", v[1])));
        }
        rows.push(InputRow {
            t: v[0],
            cmd: Command {
                thrust: v[1],
                torque: Vector3::new(v[2], v[3], v[4]),
            },
        });
    }
    if rows.is_empty() {
        return Err(ReplayError::Empty {
            file: file.to_string(),
        });
    }
    Ok(rows)
}

/// Replay the inputs and write the state at every plant step to `out`.
pub fn replay(
    vehicle: &Vehicle,
    options: PlantOptions,
    inputs: &[InputRow],
    rate_hz: f64,
    duration_s: Option<f64>,
    out: &mut impl Write,
) -> std::io::Result<usize> {
    let mut plant = Plant::new(vehicle, options, Vector3::zeros());
    let first = inputs[0].cmd;
    plant.set_rotor_speeds((first.thrust / 4.0 / vehicle.thrust_coefficient).sqrt());
    let dt = 1.0 / rate_hz;
    let end = duration_s.unwrap_or(inputs[inputs.len() - 1].t);
    let steps = (end / dt).round() as u64;
    let mut wind = Wind::calm();
    writeln!(out, "t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz")?;
    let mut idx = 0;
    let mut rows = 0;
    let write_row = |out: &mut dyn Write, t: f64, p: &Plant| -> std::io::Result<()> {
        let s = p.state();
        let q = s.q.quaternion();
        writeln!(
            out,
            "{t:.6},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9}",
            s.p.x, s.p.y, s.p.z, s.v.x, s.v.y, s.v.z, q.w, q.i, q.j, q.k, s.w.x, s.w.y, s.w.z
        )
    };
    write_row(out, 0.0, &plant)?;
    rows += 1;
    for k in 0..steps {
        let t = k as f64 * dt;
        while idx + 1 < inputs.len() && inputs[idx + 1].t <= t + 1e-12 {
            idx += 1;
        }
        let w = wind.step(0.0, dt);
        plant.step(&inputs[idx].cmd, &w, dt);
        write_row(out, (k + 1) as f64 * dt, &plant)?;
        rows += 1;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Vec<InputRow>, ReplayError> {
        parse_inputs(std::io::Cursor::new(s.to_string()), "in.csv")
    }

    #[test]
    fn refuses_bad_rows_with_line_numbers() {
        let e = parse("t,T,tau_x,tau_y,tau_z\n0,15,0,0,0\n1,15,0,0,0\n0.5,15,0,0,0\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "in.csv:4: t: time must increase, got 0.5 after 1"
        );
        let e = parse("t,T,tau_x,tau_y,tau_z\n0,NaN,0,0,0\n").unwrap_err();
        assert!(
            e.to_string().starts_with("in.csv:2: T: must be finite"),
            "{e}"
        );
        let e = parse("t,T,tau_x,tau_y,tau_z\n0,15,0,0,inf\n").unwrap_err();
        assert!(e.to_string().starts_with("in.csv:2: tau_z"), "{e}");
        let e = parse("time,T\n").unwrap_err();
        assert!(e.to_string().starts_with("in.csv:1: header"), "{e}");
        let e = parse("t,T,tau_x,tau_y,tau_z\n0,15,0,0\n").unwrap_err();
        assert!(e.to_string().contains("5 columns"), "{e}");
        assert!(matches!(
            parse("t,T,tau_x,tau_y,tau_z\n"),
            Err(ReplayError::Empty { .. })
        ));
    }

    #[test]
    fn hover_thrust_holds_position() {
        let v = crate::config::load_vehicle("iris").unwrap();
        let rows = parse(&format!(
            "t,T,tau_x,tau_y,tau_z\n0,{},0,0,0\n2,{},0,0,0\n",
            v.hover_thrust_n(),
            v.hover_thrust_n()
        ))
        .unwrap();
        let mut out = Vec::new();
        let n = replay(&v, PlantOptions::default(), &rows, 1000.0, None, &mut out).unwrap();
        assert_eq!(n, 2001);
        let text = String::from_utf8(out).unwrap();
        let last = text.lines().last().unwrap();
        let z: f64 = last.split(',').nth(3).unwrap().parse().unwrap();
        assert!(z.abs() < 1e-9, "{last}");
    }
}
