//! `hil target --domain NAME POSITION_M [--limits V,A,J]`: on-line retargeting.
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::anyhow;
use hil_interfaces::*;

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
    /// How long to wait for the trajectory's answer, in ms.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
}

/// Sends the request and reports the answer: exit 0 accepted, 3 refused, 2 malformed
/// limits, 1 no answer.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let limits = match a.limits.as_deref() {
        None => None,
        Some([v, acc, j]) => Some([*v, *acc, *j]),
        Some(other) => return Err(invalid(format!("--limits: expected V,A,J (three numbers), got {other:?}"))),
    };
    let ack = send(a, limits)?;
    if ack.accepted == 1 {
        println!("accepted: moving to {} m from setpoint tick {}", a.position_m, ack.effective_tick);
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("refused: {}", ack.reason());
        Ok(ExitStatus::Fault.into())
    }
}

fn send(a: &Args, limits: Option<[f64; 3]>) -> anyhow::Result<TargetAck> {
    let domain = Domain::open(&a.domain, "target", false)?;
    let ack_sub = domain.subscriber(&topic::TARGET_ACK, 16)?;
    let publisher =
        domain.publisher(&topic::TARGET)?.notifying(domain.notifier(ServiceId::Trajectory, WakeReason::Target)?);
    if pubsub_counts(&domain.topic(&topic::TARGET)?).1 == 0 {
        anyhow::bail!("no trajectory is listening for targets in domain '{}'", a.domain);
    }
    warm_up(&[&publisher, &ack_sub]);
    let request_id = request_id();
    let [v, acc, j] = limits.unwrap_or([0.0; 3]);
    publisher.send(TargetRequest {
        request_id,
        position_m: a.position_m,
        max_velocity_m_per_s: v,
        max_acceleration_m_per_s2: acc,
        max_jerk_m_per_s3: j,
        flags: if limits.is_some() { target_flags::LIMITS_VALID } else { 0 },
        ..Default::default()
    })?;
    await_answer(|| ack_sub.next(), |ack| ack.request_id == request_id, a.timeout_ms, &a.domain, "the trajectory")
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
