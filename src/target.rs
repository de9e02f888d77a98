//! `hil target --domain NAME POSITION_M [--limits V,A,J]`: on-line retargeting of a Ruckig
//! profile, a front for `hil tune trajectory.target_m=…` (one path, one record).
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::anyhow;
use hil_interfaces::Error;

use crate::exit::{invalid, ExitStatus};

/// Command line of `hil target`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Domain of the running scenario.
    #[arg(long)]
    pub domain: String,
    /// New target position in m (reached at rest).
    #[arg(allow_negative_numbers = true)]
    pub position_m: f64,
    /// New limits v_max, a_max, j_max in m/s, m/s², m/s³ (default: keep the current ones).
    #[arg(long, value_delimiter = ',', value_name = "V,A,J")]
    pub limits: Option<Vec<f64>>,
    /// The run's scenario.toml (default: the one the domain's logger was started with).
    #[arg(long)]
    pub scenario: Option<std::path::PathBuf>,
    /// How long to wait for the trajectory's answer, in ms.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
}

/// Sends the retarget as `hil tune trajectory.target_m=POSITION_M [limits]` does (checked
/// here, applied by the trajectory from a setpoint tick it names, recorded in `params.csv`
/// and `/hil/params` like every change) and reports the answer: exit 0 accepted, 2 refused
/// here (malformed `--limits`, a value out of range, no live run), 3 refused by the
/// trajectory (the new limits cannot hold from the motion then), 1 no answer.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let mut entries = vec![("trajectory.target_m".to_string(), a.position_m)];
    match a.limits.as_deref() {
        None => {}
        Some([v, acc, j]) => entries.extend(
            ["max_velocity_m_per_s", "max_acceleration_m_per_s2", "max_jerk_m_per_s3"]
                .into_iter()
                .map(|k| format!("trajectory.{k}"))
                .zip([*v, *acc, *j]),
        ),
        Some(other) => return Err(invalid(format!("--limits: expected V,A,J (three numbers), got {other:?}"))),
    }
    let change =
        crate::tune::Change { entries, timeout_ms: a.timeout_ms, scenario: a.scenario.clone(), ..Default::default() };
    let (_, outcome) = crate::tune::request(&a.domain, &change)?;
    match outcome {
        Ok(ack) => {
            println!("accepted: moving to {} m from setpoint tick {}", a.position_m, ack.effective_tick);
            Ok(ExitCode::SUCCESS)
        }
        Err(why) => {
            eprintln!("refused: {why}");
            Ok(ExitStatus::Fault.into())
        }
    }
}

/// A request id no other request of this host uses: the wall clock in ns.
pub fn request_id() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_nanos() as u64)
}

/// The first answer `next` yields that `is_ours`, waited for up to `timeout_ms`; the error
/// names `who` (the service asked) and `domain`.
pub fn await_answer<T>(
    mut next: impl FnMut() -> Result<Option<T>, Error>,
    is_ours: impl Fn(&T) -> bool,
    timeout_ms: u64,
    domain: &str,
    who: &str,
) -> anyhow::Result<T> {
    let until = Instant::now() + Duration::from_millis(timeout_ms);
    while Instant::now() < until {
        while let Some(ack) = next()? {
            if is_ours(&ack) {
                return Ok(ack);
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Err(anyhow!("no answer from {who} in domain '{domain}' within {timeout_ms} ms"))
}
