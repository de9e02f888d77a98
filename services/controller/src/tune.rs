//! A run-time parameter change (`hil tune`) as new [`ControllerParams`]: only the running
//! law's gains (`controller.<its section>.<key>`) may change, each named key must exist and
//! the result passes the scenario's range checks. Run once per request, off the tick: the
//! tick only swaps in the result ([`crate::ControllerCycle::retune`]).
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
    let section = params.kind.section();
    let mut table = toml::Value::try_from(params).map_err(|e| e.to_string())?;
    let mut changes: Vec<Change> = Vec::new();
    for (key, value) in entries {
        let field = gain_field(params.kind, key)?;
        let block = table.get_mut(section).and_then(|b| b.as_table_mut()).ok_or("no gains block")?;
        let old = match block.get(field) {
            Some(toml::Value::Float(v)) => *v,
            _ => {
                let keys: Vec<String> = block
                    .iter()
                    .filter(|(_, v)| v.is_float())
                    .map(|(k, _)| format!("controller.{section}.{k}"))
                    .collect();
                return Err(format!(
                    "unknown key {key}: the tunable keys of {} are {}",
                    params.kind.key(),
                    keys.join(", ")
                ));
            }
        };
        if changes.iter().any(|c| c.key == key) {
            return Err(format!("{key}: given twice"));
        }
        block.insert(field.to_string(), toml::Value::Float(value));
        changes.push(Change { key: key.to_string(), old, new: value });
    }
    if changes.is_empty() {
        return Err("no KEY=VALUE given".into());
    }
    let new: ControllerParams = table.try_into().map_err(|e: toml::de::Error| e.message().to_string())?;
    let mut errors = Vec::new();
    new.validate(period_s, &mut errors);
    if let Some(e) = errors.first() {
        return Err(format!("controller.{}: {}", e.key, e.message));
    }
    Ok((new, changes))
}

/// The field of `key` in the gains block of `kind`, or why it is not tunable.
fn gain_field(kind: ControllerKind, key: &str) -> Result<&str, String> {
    let section = kind.section();
    let own = format!("controller.{section}.");
    if let Some(field) = key.strip_prefix(own.as_str()) {
        return Ok(field);
    }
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
