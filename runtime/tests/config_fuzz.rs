//! Config files at the boundary, fuzzed (proptest, 3,000 cases per property: bounded, for
//! CI): any text, and the shipped scenarios and deployments with characters replaced,
//! inserted or cut, load or are refused with an error — never a panic.

use std::path::{Path, PathBuf};

use flight::scenario::Scenario;
use proptest::prelude::*;
use runtime::deployment::Deployment;

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn shipped(dir: &str) -> Vec<(PathBuf, String)> {
    let mut v: Vec<(PathBuf, String)> = std::fs::read_dir(root().join(dir))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| {
            let t = std::fs::read_to_string(&p).unwrap();
            (p, t)
        })
        .collect();
    v.sort();
    v
}

/// Characters that matter to TOML and to our fields.
const ALPHABET: &[u8] = b"=[]{}\"'.,#\n -_0123456789eE+naninfxyz";

fn mutate(text: &str, edits: &[(usize, u8, u8)]) -> String {
    String::from_utf8_lossy(&flight::fuzz::mutate(text.as_bytes(), edits, ALPHABET)).into_owned()
}

fn load_both(text: &str, path: &Path) {
    let _ = Scenario::from_toml_str(text, path);
    let _ = Deployment::from_toml_str(text, path);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    #[test]
    fn shipped_scenarios_mutated_load_or_are_refused(
        which in any::<usize>(),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6),
    ) {
        let files = shipped("configs/scenarios");
        let (p, t) = &files[which % files.len()];
        let _ = Scenario::from_toml_str(&mutate(t, &edits), p);
    }

    #[test]
    fn shipped_deployments_mutated_load_or_are_refused(
        which in any::<usize>(),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6),
    ) {
        let files = shipped("configs/deployments");
        let (p, t) = &files[which % files.len()];
        let _ = Deployment::from_toml_str(&mutate(t, &edits), p);
    }

    #[test]
    fn any_text_loads_or_is_refused(text in "[=\\[\\]{}\"a-z_0-9.\\n -]{0,200}") {
        load_both(&text, &root().join("configs/scenarios/hover.toml"));
    }
}

#[test]
fn the_unmutated_files_load() {
    for (p, t) in shipped("configs/scenarios") {
        Scenario::from_toml_str(&t, &p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    for (p, t) in shipped("configs/deployments") {
        Deployment::from_toml_str(&t, &p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
}
