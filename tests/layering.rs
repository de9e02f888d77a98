//! Dependencies point down: the harness links only the contract and the runtime, and each
//! process only what it runs (`docs/src/architecture.md`, "Crates and their dependencies").
//! Read from `cargo tree` over the lockfile (offline: nothing is fetched).
use std::process::Command;

/// The crates `package` links (normal dependencies, the package itself included).
fn linked(package: &str) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "-e", "normal", "--prefix", "none", "-p", package])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "cargo tree -p {package}: {}", String::from_utf8_lossy(&out.stderr));
    let mut names: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect();
    names.sort();
    names.dedup();
    names
}

fn assert_links_none(package: &str, forbidden: &[&str]) {
    let have = linked(package);
    assert!(have.iter().any(|n| n == package), "{package} is in its own tree: {have:?}");
    let found: Vec<&&str> = forbidden.iter().filter(|f| have.iter().any(|n| n == *f)).collect();
    assert!(found.is_empty(), "{package} links {found:?}");
}

const RECORD: [&str; 4] = ["mcap", "zstd", "csv", "hdrhistogram"];

#[test]
fn the_harness_knows_only_the_contract_and_the_runtime() {
    let have = linked("hil-node");
    let ours: Vec<&String> = have.iter().filter(|n| n.starts_with("hil-")).collect();
    assert_eq!(ours, ["hil-interfaces", "hil-model", "hil-node", "hil-runtime"], "hil-node links {ours:?}");
}

#[test]
fn each_process_links_only_what_it_runs() {
    let services = ["hil-plant", "hil-controller", "hil-trajectory", "hil-logger"];
    for (process, own) in [
        ("hil-controller-node", "hil-controller"),
        ("hil-trajectory-node", "hil-trajectory"),
        ("hil-plant-node", "hil-plant"),
    ] {
        let others: Vec<&str> = services.iter().copied().filter(|s| *s != own).collect();
        assert_links_none(process, &[others.as_slice(), &RECORD[..]].concat());
    }
    assert_links_none("hil-logger-node", &["hil-plant", "hil-controller", "hil-trajectory", "rsruckig", "rand"]);
    assert_links_none("hil-controller-node", &["rsruckig", "rand"]);
    // the parameters sit below every service
    assert_links_none("hil-scenario", &services);
}
