//! What a run leaves on the host, and removing it. Every shared-memory object and file of
//! a run is named `hil_<domain>_…` (in `/dev/shm` and under iceoryx2's root directory), so
//! a domain's resources can be found by name; whether a domain is still in use is asked
//! of iceoryx2 itself (its nodes' liveness), never guessed from file ages alone.
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::ports::{domain_prefix, validate_domain};

/// Where the shared-memory segments live.
const SHM_DIR: &str = "/dev/shm";

/// The resources of one domain on this host.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DomainResources {
    /// The domain.
    pub domain: String,
    /// Nodes whose process is alive (a run in progress, or a tool attached).
    pub alive_nodes: usize,
    /// Nodes whose process died without cleaning up.
    pub dead_nodes: usize,
    /// Nodes whose state cannot be read (another user's).
    pub inaccessible_nodes: usize,
    /// Files and segments named for the domain.
    pub files: Vec<PathBuf>,
    /// Their total size.
    pub bytes: u64,
    /// Time since the newest of them was modified.
    pub newest_age: Duration,
}

impl DomainResources {
    /// Whether nothing of the domain is in use: no node alive or unreadable, and no file
    /// younger than `quiet` (a run that is just starting has files before its node is
    /// registered).
    pub fn is_stale(&self, quiet: Duration) -> bool {
        self.alive_nodes == 0 && self.inaccessible_nodes == 0 && (self.dead_nodes > 0 || self.newest_age >= quiet)
    }
}

/// The domain a resource file name belongs to: `hil_<domain>_<20 or more hex digits>…`.
/// Domains may contain `_`, so the domain ends before the first `_` that is followed by a
/// long run of hex digits (iceoryx2's hashes and ids).
pub fn domain_of(file_name: &str) -> Option<&str> {
    let rest = file_name.strip_prefix("hil_")?;
    let bytes = rest.as_bytes();
    for (i, &b) in bytes.iter().enumerate() {
        if b == b'_' {
            let hex = bytes[i + 1..].iter().take_while(|c| c.is_ascii_hexdigit()).count();
            if hex >= 20 {
                let d = &rest[..i];
                return validate_domain(d).is_ok().then_some(d);
            }
        }
    }
    None
}

fn iceoryx2_root() -> PathBuf {
    PathBuf::from(crate::ports::host_config().global.root_path().to_string())
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let p = e.path();
        match e.file_type() {
            Ok(t) if t.is_dir() => walk(&p, out),
            Ok(_) => out.push(p),
            Err(_) => {}
        }
    }
}

/// Every file of every `hil_` domain on this host, by domain.
fn files_by_domain() -> std::collections::BTreeMap<String, Vec<PathBuf>> {
    let mut all = Vec::new();
    walk(Path::new(SHM_DIR), &mut all);
    walk(&iceoryx2_root(), &mut all);
    let mut map = std::collections::BTreeMap::<String, Vec<PathBuf>>::new();
    for p in all {
        if let Some(d) = p.file_name().and_then(|n| n.to_str()).and_then(domain_of) {
            map.entry(d.to_string()).or_default().push(p);
        }
    }
    map
}

fn domain_config(domain: &str) -> Option<Config> {
    let mut config = crate::ports::host_config();
    config.global.prefix = FileName::new(domain_prefix(domain).as_bytes()).ok()?;
    Some(config)
}

/// The services of a run (plant, controller, trajectory, logger) whose nodes in `domain` are
/// alive: a run in progress there. A tool attached (`hil monitor`, a watcher waiting for a
/// run to start) is not one.
pub fn live_services(domain: &str) -> Vec<&'static str> {
    let mut out = Vec::new();
    if let Some(config) = domain_config(domain) {
        let _ = Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Alive(v) = state {
                let name = v.details().as_ref().map(|d| d.name().to_string()).unwrap_or_default();
                if let Some(s) = crate::ServiceId::ALL.iter().find(|s| s.name() == name) {
                    out.push(s.name());
                }
            }
            CallbackProgression::Continue
        });
    }
    out
}

/// The nodes of `domain` as (alive, dead, inaccessible).
fn node_counts(config: &Config) -> (usize, usize, usize) {
    let (mut alive, mut dead, mut inaccessible) = (0, 0, 0);
    let _ = Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(_) => dead += 1,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => inaccessible += 1,
        }
        CallbackProgression::Continue
    });
    (alive, dead, inaccessible)
}

fn describe(domain: &str, files: Vec<PathBuf>) -> DomainResources {
    let now = SystemTime::now();
    let (mut bytes, mut newest) = (0, Duration::MAX);
    for f in &files {
        if let Ok(m) = std::fs::metadata(f) {
            bytes += m.len();
            if let Some(age) = m.modified().ok().and_then(|t| now.duration_since(t).ok()) {
                newest = newest.min(age);
            }
        }
    }
    let (alive_nodes, dead_nodes, inaccessible_nodes) = domain_config(domain).map_or((0, 0, 0), |c| node_counts(&c));
    DomainResources {
        domain: domain.into(),
        alive_nodes,
        dead_nodes,
        inaccessible_nodes,
        files,
        bytes,
        newest_age: if newest == Duration::MAX { Duration::ZERO } else { newest },
    }
}

/// Every `hil_` domain with resources on this host.
pub fn scan() -> Vec<DomainResources> {
    files_by_domain().into_iter().map(|(d, files)| describe(&d, files)).collect()
}

/// The resources of one domain.
pub fn inspect(domain: &str) -> DomainResources {
    let files = files_by_domain().remove(domain).unwrap_or_default();
    describe(domain, files)
}

/// Why [`remove`] left a domain as it was.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RemoveError {
    /// The name is not a domain name.
    #[error("domain '{domain}': not a valid domain name")]
    InvalidName {
        /// The name given.
        domain: String,
    },
    /// A node of the domain is alive, or cannot be read: the domain may be in use.
    #[error("domain '{domain}' is in use ({alive} live nodes, {inaccessible} unreadable): not removed")]
    InUse {
        /// The domain.
        domain: String,
        /// Its live nodes.
        alive: usize,
        /// Its nodes that cannot be read.
        inaccessible: usize,
    },
}

/// Removes what `domain` left behind: first iceoryx2's own clean-up of its dead nodes,
/// then every file still named for it. Refuses while a node of the domain is alive (or
/// cannot be read). Returns the number of files removed.
pub fn remove(domain: &str) -> Result<usize, RemoveError> {
    let config = domain_config(domain).ok_or_else(|| RemoveError::InvalidName { domain: domain.into() })?;
    let (alive, _, inaccessible) = node_counts(&config);
    if alive + inaccessible > 0 {
        return Err(RemoveError::InUse { domain: domain.into(), alive, inaccessible });
    }
    let _ = Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            let id = *view.id();
            if let Err(e) = view.try_remove_stale_resources() {
                eprintln!("warning: domain '{domain}': stale node {id:?} not fully removed: {e:?}");
            }
        }
        CallbackProgression::Continue
    });
    let mut removed = 0;
    let mut dirs = std::collections::BTreeSet::new();
    let nodes = iceoryx2_root().join("nodes");
    for f in files_by_domain().remove(domain).unwrap_or_default() {
        if std::fs::remove_file(&f).is_ok() {
            removed += 1;
            if let Some(d) = f.parent().filter(|d| d.starts_with(&nodes) && *d != nodes) {
                dirs.insert(d.to_path_buf());
            }
        }
    }
    // the node directories this domain's files left empty (another run's, empty for a
    // moment between iceoryx2's creating it and its first file, are not this one's to take)
    for d in dirs {
        if std::fs::read_dir(&d).is_ok_and(|mut e| e.next().is_none()) {
            let _ = std::fs::remove_dir(&d);
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_domain_is_read_from_the_file_name() {
        let h = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        assert_eq!(domain_of(&format!("hil_run12x3fn0_{h}_node.0_10_0.global_mgmt")), Some("run12x3fn0"));
        assert_eq!(domain_of(&format!("hil_t_a_b_{h}.service")), Some("t_a_b"));
        assert_eq!(domain_of("hil_a_b_316912698630963396130352662121.event"), Some("a_b"));
        // a short hex part belongs to the domain
        assert_eq!(domain_of(&format!("hil_tstack_1_2_17cdcc16_{h}.dynamic")), Some("tstack_1_2_17cdcc16"));
        assert_eq!(domain_of("other_x_12345678901234567890123"), None);
        assert_eq!(domain_of("hil_noid.service"), None);
    }
}
