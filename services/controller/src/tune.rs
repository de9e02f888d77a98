//! A run-time parameter change (`hil tune`) as new [`ControllerParams`]: only the running
//! law's gains (`controller.<its section>.<key>`) may change, each named key must exist and
//! the result passes the scenario's range checks. Run once per request, off the tick: the
//! tick only swaps in the result ([`crate::ControllerCycle::retune`]).
use hil_interfaces::{tune_key, TuneAck, TuneRequest, TUNE_KEYS};

use crate::{ControllerKind, ControllerParams};

/// One accepted key: its full name, old and new value.
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    /// `controller.circ.k1`.
    pub key: String,
    /// Value before.
    pub old: f64,
    /// Value after.
    pub new: f64,
}

/// `params` with `entries` (full keys, values) applied, and the changes; `Err` names the
/// key and what is allowed.
pub fn tuned<'a>(
    params: &ControllerParams,
    period_s: f64,
    entries: impl IntoIterator<Item = (&'a str, f64)>,
) -> Result<(ControllerParams, Vec<Change>), String> {
    let mut changes = Vec::new();
    let new = apply_entries(params, period_s, entries, |key, old, new| {
        changes.push(Change { key: key.to_string(), old, new })
    })?;
    Ok((new, changes))
}

/// The controller's decoding of a request: the new parameters and the answer with each key's
/// old and new value (`effective_tick` left for the tick it lands at). Allocates nothing when
/// the change is accepted (the loop's allocation count stays as without tuning); a refusal's
/// reason is formatted.
pub fn apply(
    params: &ControllerParams,
    period_s: f64,
    req: &TuneRequest,
) -> Result<(ControllerParams, TuneAck), String> {
    let mut ack = TuneAck { accepted: 1, ..TuneAck::refused(req.request_id, "") };
    let mut n = 0;
    let new = apply_entries(params, period_s, req.entries(), |key, old, new| {
        (ack.keys[n], ack.old[n], ack.new[n]) = (tune_key(key), old, new);
        n += 1;
    })?;
    ack.count = n as u32;
    Ok((new, ack))
}

/// `params` with `entries` applied, `each(key, old, new)` called per key; no allocation
/// unless refused.
fn apply_entries<'a>(
    params: &ControllerParams,
    period_s: f64,
    entries: impl IntoIterator<Item = (&'a str, f64)>,
    mut each: impl FnMut(&'a str, f64, f64),
) -> Result<ControllerParams, String> {
    let mut new = *params;
    let mut seen: [&str; TUNE_KEYS] = [""; TUNE_KEYS];
    let mut n = 0;
    for (key, value) in entries {
        let field = gain_field(params.kind, key)?;
        let Some(old) = params.gain(field) else {
            let section = params.kind.section();
            let mut keys = Vec::new();
            params.each_gain(|k, _| keys.push(format!("controller.{section}.{k}")));
            return Err(format!(
                "unknown key {key}: the tunable keys of {} are {}",
                params.kind.key(),
                keys.join(", ")
            ));
        };
        if seen[..n].contains(&key) {
            return Err(format!("{key}: given twice"));
        }
        if n == TUNE_KEYS {
            return Err(format!("at most {TUNE_KEYS} keys per change"));
        }
        new = new.with_gain(field, value).ok_or_else(|| format!("{key}: not a gain"))?;
        seen[n] = key;
        n += 1;
        each(key, old, value);
    }
    if n == 0 {
        return Err("no KEY=VALUE given".into());
    }
    let mut errors = Vec::new();
    new.validate(period_s, &mut errors);
    if let Some(e) = errors.first() {
        return Err(format!("controller.{}: {}", e.key, e.message));
    }
    Ok(new)
}

/// The field of `key` in the gains block of `kind`, or why it is not tunable.
fn gain_field(kind: ControllerKind, key: &str) -> Result<&str, String> {
    let section = kind.section();
    let field = key.strip_prefix("controller.").and_then(|k| k.strip_prefix(section)).and_then(|k| k.strip_prefix('.'));
    if let Some(field) = field {
        return Ok(field);
    }
    let own = format!("controller.{section}.");
    let rest = key.strip_prefix("controller.").unwrap_or("");
    let other = ControllerKind::REGISTERED.iter().find(|k| rest.starts_with(&format!("{}.", k.section())));
    Err(match other {
        Some(k) => {
            format!("{key}: a key of another law ({}); this run's law is {} (keys {own}*)", k.section(), kind.key())
        }
        None => format!("{key}: not tunable while running: only the running law's gains are ({own}*)"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_running_laws_gains_change_and_nothing_else() {
        let p = ControllerParams::default();
        let (q, ch) =
            tuned(&p, 500e-6, [("controller.circ.k1", 2.5 * p.circ.k1), ("controller.circ.k2", 7.0)]).unwrap();
        assert_eq!((q.circ.k1, q.circ.k2), (2.5 * p.circ.k1, 7.0));
        assert_eq!(ch[0], Change { key: "controller.circ.k1".into(), old: p.circ.k1, new: 2.5 * p.circ.k1 });
        assert_eq!(ControllerParams { circ: p.circ, ..q }, p, "only the named keys changed");
        let err = |e: &[(&str, f64)]| tuned(&p, 500e-6, e.iter().copied()).unwrap_err();
        assert!(err(&[("controller.pi.kp", 1.0)]).contains("another law"), "{}", err(&[("controller.pi.kp", 1.0)]));
        assert!(err(&[("controller.circ.nope", 1.0)]).starts_with("unknown key controller.circ.nope: the tunable keys"));
        assert!(err(&[("controller.valve_limit_v", 5.0)]).contains("not tunable"));
        assert!(err(&[("controller.circ.k1", f64::NAN)]).contains("controller.circ.k1"));
        assert!(err(&[("controller.circ.k1", 1.0), ("controller.circ.k1", 2.0)]).contains("given twice"));
        assert!(err(&[]).contains("no KEY=VALUE"));
    }
}
