//! No build step. This script exists so the root package can declare, as build-dependencies,
//! the features the workspace build turns on in crates built for the host (build scripts and
//! proc macros): see the feature-alignment block in Cargo.toml.

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
}
