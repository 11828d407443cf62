//! `shared_types`: what quadstack processes exchange, defined once, and no logic:
//!
//! - [`messages`]: plain-old-data messages (`#[repr(C)]`, `Copy`, fixed size, explicit
//!   padding, an explicit versioned `type_name`), every field with its unit and frame: NED
//!   inertial, FRD body, SI units, quaternions `[w, x, y, z]` body to NED. Every message
//!   carries `timestamp_ns` (the simulation or monotonic time of the state it was computed
//!   from) and `seq` (the plant step it belongs to).
//! - [`processes`]: the topics and the process table (which process reads and writes what,
//!   in which order they start, which is the plant side).
//! - [`wire`]: the codec for everything that leaves shared memory (UDP, Zenoh, files).

pub mod messages;
pub mod processes;
pub mod px4;
pub mod wire;

pub use messages::*;
pub use processes::{
    iceoryx2_prefix, service_name, Delivery, Graph, Process, ProcessKind, Topic, Unproduced, Uses,
    When, PROCESS_TABLE,
};

/// Root of every Zenoh key: `quadstack/<vehicle_id>/...` (design.md §5).
pub const ZENOH_ROOT: &str = "quadstack";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        // A change here is a protocol change: bump the type_name version.
        assert_eq!(
            std::mem::size_of::<Sensors>(),
            8 * 2 + 8 * 3 * 2 + 8 * 4 + 8 * 3 + 8 + 8
        );
        assert_eq!(std::mem::size_of::<VehicleState>(), 8 * 2 + 8 * 16);
        assert_eq!(
            std::mem::size_of::<ActuatorCommand>(),
            8 * 2 + 8 * 4 + 4 * 2
        );
        assert_eq!(
            std::mem::size_of::<RateThrustSetpoint>(),
            8 * 2 + 8 * 5 + 4 * 2
        );
        assert_eq!(
            std::mem::size_of::<ThrustVectorSetpoint>(),
            8 * 2 + 8 * 16 + 8
        );
        assert_eq!(std::mem::size_of::<NamedGain>(), 32);
        assert_eq!(std::mem::size_of::<TrajectorySpec>(), 8 + 8 * 10);
    }

    #[test]
    fn every_process_has_one_entry_and_the_table_is_consistent() {
        for (i, k) in PROCESS_TABLE.iter().enumerate() {
            assert_eq!(k.process.kind(), k, "{}", k.name);
            assert_eq!(Process::from_name(k.name), Some(k.process));
            assert_eq!(Process::from_index(k.process as u32), Some(k.process));
            if i > 0 {
                assert!(
                    PROCESS_TABLE[i - 1].start_order <= k.start_order,
                    "the table is in start order"
                );
            }
        }
        // Two plant sides, one per deployment: the built-in plant or PX4.
        assert_eq!(PROCESS_TABLE.iter().filter(|k| k.plant_side).count(), 3);
        let px4 = Graph {
            processes: vec![
                Process::MavlinkBridge,
                Process::PositionControl,
                Process::AttitudeControl,
                Process::GroundLink,
            ],
            fusing: false,
        };
        assert_eq!(px4.check(), Ok(()));
        assert_eq!(px4.second_producer(), None);
        assert_eq!(px4.consumers(Topic::State), 2);
        assert_eq!(px4.plant_side(), Some(Process::MavlinkBridge));
        let both = Graph {
            processes: vec![Process::MavlinkBridge, Process::Estimator],
            fusing: false,
        };
        assert_eq!(
            both.second_producer(),
            Some((Topic::State, Process::Estimator, Process::MavlinkBridge))
        );
        let all = Graph {
            processes: PROCESS_TABLE
                .iter()
                .map(|k| k.process)
                .filter(|p| !matches!(p, Process::MavlinkBridge | Process::Px4Sim))
                .collect(),
            fusing: false,
        };
        assert_eq!(all.second_producer(), None);
        assert_eq!(all.check(), Ok(()));
        assert_eq!(all.consumers(Topic::State), 2);
        assert_eq!(all.consumers(Topic::ThrustVectorSp), 2);
        let fusing = Graph {
            fusing: true,
            ..all.clone()
        };
        assert_eq!(fusing.consumers(Topic::State), 3);
        assert_eq!(fusing.consumers(Topic::Truth), 0);
        let no_estimator = Graph {
            processes: vec![
                Process::HilBridge,
                Process::PositionControl,
                Process::AttitudeControl,
            ],
            fusing: false,
        };
        assert_eq!(
            no_estimator.check(),
            Err(Unproduced {
                topic: Topic::State,
                needed_by: Process::AttitudeControl
            })
        );
    }

    #[test]
    fn names_are_per_instance_and_text_fields_round_trip() {
        assert_eq!(service_name("t1", Topic::State), "quadstack/t1/state");
        assert_ne!(
            service_name("a", Topic::State),
            service_name("b", Topic::State)
        );
        let f: [u8; 8] = put_text("kp");
        assert_eq!(text(&f), "kp");
        let f: [u8; 4] = put_text("añññ");
        assert_eq!(text(&f), "añ", "cut at a character boundary");
    }
}
