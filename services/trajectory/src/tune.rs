//! A run-time change of the running profile (`hil tune trajectory.KEY=VALUE`) as new
//! [`TrajectoryParams`]: only keys of the running profile, named as in the scenario's
//! `[trajectory]`, and the result passes the scenario's own range checks (the stroke, the
//! sample rate, the valve's peak speed). Run once per request, off the tick: the tick only
//! samples the blend ([`crate::Generator::retune`]).
//!
//! A Ruckig profile has no amplitude to blend: it changes by moving to a new target
//! ([`retargeted`], [`crate::Generator::retarget`]), `trajectory.target_m` and optionally its
//! limits, as `hil target` asks. The waypoints after the retarget are dropped (the profile
//! holds the new target at rest); a change of limits alone is not one, since it would
//! need a target to aim at.
use crate::{retarget_errors, MotionBounds, Retarget, TrajectoryParams};

/// The keys of a Ruckig retarget (without the `trajectory.` prefix): the target, then the
/// limits, named as the scenario's `[trajectory]` names them.
pub const RETARGET_KEYS: [&str; 4] =
    ["target_m", "max_velocity_m_per_s", "max_acceleration_m_per_s2", "max_jerk_m_per_s3"];

/// Whether `key` (full) is the target of a Ruckig retarget: not a scenario key, so the
/// record's later readers (`hil tune`'s check, `hil replay`) take it as a retarget rather
/// than a `--set`.
pub fn is_target_key(key: &str) -> bool {
    key == "trajectory.target_m"
}

/// One accepted key: its full name, old and new value (the controller's twin, without a
/// dependency on it).
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    /// `trajectory.amplitude_m`.
    pub key: String,
    /// Value before.
    pub old: f64,
    /// Value after.
    pub new: f64,
}

/// The tunable keys of `p`'s kind (without the `trajectory.` prefix), or why it has none.
pub fn tunable_keys(p: &TrajectoryParams) -> Result<&'static [&'static str], String> {
    match p {
        TrajectoryParams::ArctanSine { .. } => Ok(&["amplitude_m", "frequency_hz"]),
        TrajectoryParams::Sine(_) => Ok(&["amplitude_m", "frequency_hz", "offset_m"]),
        TrajectoryParams::Ruckig(_) => Ok(&RETARGET_KEYS),
        TrajectoryParams::Sinestream(_) | TrajectoryParams::Chirp(_) => Err(format!(
            "trajectory.kind = \"{}\" cannot change while running: its plan is the frequency response's \
             measurement (`hil freqresp`); change the scenario and run it again",
            kind(p)
        )),
    }
}

/// The scenario's name of `p`'s kind.
pub fn kind(p: &TrajectoryParams) -> &'static str {
    match p {
        TrajectoryParams::ArctanSine { .. } => "arctan_sine",
        TrajectoryParams::Ruckig(_) => "ruckig",
        TrajectoryParams::Sine(_) => "sine",
        TrajectoryParams::Sinestream(_) => "sinestream",
        TrajectoryParams::Chirp(_) => "chirp",
    }
}

/// `params` with `entries` (full keys, values) applied, and the changes; `Err` names the
/// key and what is allowed. `bounds` and `period_s` are the run's (as the scenario checks).
pub fn tuned<'a>(
    params: &TrajectoryParams,
    bounds: &MotionBounds,
    period_s: f64,
    entries: impl IntoIterator<Item = (&'a str, f64)>,
) -> Result<(TrajectoryParams, Vec<Change>), String> {
    let keys = tunable_keys(params)?;
    if matches!(params, TrajectoryParams::Ruckig(_)) {
        return Err(
            "trajectory.kind = \"ruckig\" changes by a retarget (tune::retargeted), not by new parameters".into()
        );
    }
    let mut new = params.clone();
    let mut changes: Vec<Change> = Vec::new();
    for (key, value) in entries {
        let field = key.strip_prefix("trajectory.").unwrap_or("");
        let Some(slot) = keys.contains(&field).then(|| field_of(&mut new, field)).flatten() else {
            let list: Vec<String> = keys.iter().map(|k| format!("trajectory.{k}")).collect();
            let (kind, list) = (kind(params), list.join(", "));
            return Err(if is_target_key(key) {
                format!("{key}: a retarget (`hil target`) needs trajectory.kind = \"ruckig\"; this run's \"{kind}\" tunes {list}")
            } else {
                format!("unknown key {key}: the tunable keys of trajectory.kind = \"{kind}\" are {list}")
            });
        };
        if changes.iter().any(|c| c.key == key) {
            return Err(format!("{key}: given twice"));
        }
        changes.push(Change { key: key.to_string(), old: *slot, new: value });
        *slot = value;
    }
    if changes.is_empty() {
        return Err("no KEY=VALUE given".into());
    }
    let mut errors = Vec::new();
    new.validate(bounds, period_s, &mut errors);
    if let Some(e) = errors.first() {
        return Err(format!("trajectory.{}: {}", e.key, e.message));
    }
    Ok((new, changes))
}

/// A Ruckig retarget from `entries` (full keys): `trajectory.target_m`, required, and any of
/// the limits, the others kept at `limits_now` (v_max, a_max, j_max of the motion now);
/// range-checked as the trajectory checks it. `Err` names the key and what is allowed.
pub fn retargeted<'a>(
    limits_now: [f64; 3],
    bounds: &MotionBounds,
    entries: impl IntoIterator<Item = (&'a str, f64)>,
) -> Result<Retarget, String> {
    let (mut target, mut limits, mut seen) = (None, limits_now, [false; 4]);
    for (key, value) in entries {
        let field = key.strip_prefix("trajectory.").unwrap_or("");
        let Some(i) = RETARGET_KEYS.iter().position(|k| *k == field) else {
            let list: Vec<String> = RETARGET_KEYS.iter().map(|k| format!("trajectory.{k}")).collect();
            return Err(format!(
                "unknown key {key}: the tunable keys of trajectory.kind = \"ruckig\" are {} (a retarget)",
                list.join(", ")
            ));
        };
        if std::mem::replace(&mut seen[i], true) {
            return Err(format!("{key}: given twice"));
        }
        match i {
            0 => target = Some(value),
            _ => limits[i - 1] = value,
        }
    }
    let Some(position_m) = target else {
        return Err("trajectory.target_m: required: a ruckig profile changes by a retarget, one move at the \
                    given limits to a target held at rest (the rest of the program is dropped)"
            .into());
    };
    let r = Retarget { position_m, limits: seen[1..].contains(&true).then_some(limits) };
    match retarget_errors(&r, bounds, "target_m").first() {
        Some(e) => Err(format!("trajectory.{}: {}", e.key, e.message)),
        None => Ok(r),
    }
}

/// The value retarget key `key` (full) had in the motion `now` (target, limits), as
/// [`crate::RuckigGenerator::aim_now`] gives it: a retarget's old values.
pub fn retarget_old(key: &str, now: (f64, [f64; 3])) -> Option<f64> {
    let field = key.strip_prefix("trajectory.")?;
    match RETARGET_KEYS.iter().position(|k| *k == field)? {
        0 => Some(now.0),
        i => Some(now.1[i - 1]),
    }
}

/// The value of tunable `field` in `p`.
fn field_of<'p>(p: &'p mut TrajectoryParams, field: &str) -> Option<&'p mut f64> {
    match (p, field) {
        (TrajectoryParams::ArctanSine { amplitude_m, .. }, "amplitude_m") => Some(amplitude_m),
        (TrajectoryParams::ArctanSine { frequency_hz, .. }, "frequency_hz") => Some(frequency_hz),
        (TrajectoryParams::Sine(s), "amplitude_m") => Some(&mut s.amplitude_m),
        (TrajectoryParams::Sine(s), "frequency_hz") => Some(&mut s.frequency_hz),
        (TrajectoryParams::Sine(s), "offset_m") => Some(&mut s.offset_m),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ChirpParams, SineParams};

    const B: MotionBounds =
        MotionBounds { stroke_min_m: -0.04, stroke_max_m: 0.04, valve_velocity_limit_m_per_s: 0.2958 };
    const T: f64 = 500e-6;

    #[test]
    fn the_running_profiles_keys_change_and_nothing_else() {
        let p = TrajectoryParams::default();
        let (q, ch) = tuned(&p, &B, T, [("trajectory.amplitude_m", 0.015), ("trajectory.frequency_hz", 1.0)]).unwrap();
        assert_eq!(q, TrajectoryParams::ArctanSine { amplitude_m: 0.015, frequency_hz: 1.0 });
        assert_eq!(ch[0], Change { key: "trajectory.amplitude_m".into(), old: 0.02, new: 0.015 });
        assert_eq!(ch[1], Change { key: "trajectory.frequency_hz".into(), old: 0.5, new: 1.0 });
        let err = |p: &TrajectoryParams, e: &[(&str, f64)]| tuned(p, &B, T, e.iter().copied()).unwrap_err();
        assert_eq!(
            err(&p, &[("trajectory.offset_m", 0.001)]),
            "unknown key trajectory.offset_m: the tunable keys of trajectory.kind = \"arctan_sine\" are \
             trajectory.amplitude_m, trajectory.frequency_hz"
        );
        assert_eq!(
            err(&p, &[("trajectory.amplitude_m", 0.05)]),
            "trajectory.amplitude_m: 0.05 is out of range: allowed 0 ..= 0.04 m (inside the stroke)"
        );
        assert!(err(&p, &[("trajectory.frequency_hz", f64::NAN)]).starts_with("trajectory.frequency_hz: NaN"));
        assert!(err(&p, &[("trajectory.amplitude_m", 0.01), ("trajectory.amplitude_m", 0.02)]).contains("given twice"));
        assert!(err(&p, &[("trajectory.target_m", 0.01)]).starts_with(
            "trajectory.target_m: a retarget (`hil target`) needs trajectory.kind = \"ruckig\"; this run's \"arctan_sine\""
        ));
        assert!(err(&p, &[]).contains("no KEY=VALUE"));
    }

    #[test]
    fn a_sine_keeps_its_peak_speed_refusal_and_other_kinds_are_refused_with_the_reason() {
        let s = TrajectoryParams::Sine(SineParams {
            offset_m: 0.0,
            amplitude_m: 0.001,
            frequency_hz: 5.0,
            onset_periods: 2.0,
        });
        let (q, _) = tuned(&s, &B, T, [("trajectory.offset_m", 0.002)]).unwrap();
        assert!(matches!(q, TrajectoryParams::Sine(p) if p.offset_m == 0.002));
        // 0.01 m at 5 Hz: 0.314 m/s, more than the valve's 0.2958 m/s
        let e = tuned(&s, &B, T, [("trajectory.amplitude_m", 0.01)]).unwrap_err();
        assert!(e.starts_with("trajectory.amplitude_m: 0.01 m at 5 Hz asks for a peak speed"), "{e}");
        assert!(e.contains("allowed amplitude at most"), "{e}");
        let e = tuned(&s, &B, T, [("trajectory.frequency_hz", 500.0)]).unwrap_err();
        assert!(e.starts_with("trajectory.frequency_hz: 500 is out of range"), "{e}");
        let e = tuned(&chirp(), &B, T, [("trajectory.amplitude_m", 0.002)]).unwrap_err();
        assert!(e.starts_with("trajectory.kind = \"chirp\" cannot change while running"), "{e}");
        let ruckig = TrajectoryParams::Ruckig(one_move());
        assert!(tuned(&ruckig, &B, T, [("trajectory.max_velocity_m_per_s", 0.1)]).unwrap_err().contains("retarget"));
    }

    #[test]
    fn a_ruckig_profile_changes_by_a_retarget_with_its_old_values_from_the_motion() {
        const L: [f64; 3] = [0.1, 1.0, 50.0];
        let r = retargeted(L, &B, [("trajectory.target_m", 0.015)]).unwrap();
        assert_eq!(r, Retarget { position_m: 0.015, limits: None });
        let r = retargeted(L, &B, [("trajectory.max_jerk_m_per_s3", 20.0), ("trajectory.target_m", -0.01)]).unwrap();
        assert_eq!(r, Retarget { position_m: -0.01, limits: Some([0.1, 1.0, 20.0]) }, "the other limits kept");
        let err = |e: &[(&str, f64)]| retargeted(L, &B, e.iter().copied()).unwrap_err();
        assert!(err(&[("trajectory.max_velocity_m_per_s", 0.05)]).starts_with("trajectory.target_m: required"));
        assert_eq!(
            err(&[("trajectory.target_m", 0.1)]),
            "trajectory.target_m: 0.1 is out of range: allowed -0.04 ..= 0.04 m (inside the stroke)"
        );
        assert!(err(&[("trajectory.target_m", 0.0), ("trajectory.max_velocity_m_per_s", 0.0)])
            .starts_with("trajectory.max_velocity_m_per_s: 0 is out of range"));
        assert!(err(&[("trajectory.amplitude_m", 0.01)]).starts_with(
            "unknown key trajectory.amplitude_m: the tunable keys of trajectory.kind = \"ruckig\" are trajectory.target_m, "
        ));
        assert!(err(&[("trajectory.target_m", 0.0), ("trajectory.target_m", 0.01)]).contains("given twice"));
        // the old values: the generator's aim now (the first waypoint before the move starts)
        let ruckig = one_move();
        let mut g = crate::RuckigGenerator::new(&ruckig, T);
        assert_eq!(g.aim_now(), (0.01, L));
        for k in 0..100 {
            g.next(k);
        }
        let r =
            retargeted(g.aim_now().1, &B, [("trajectory.target_m", -0.02), ("trajectory.max_velocity_m_per_s", 0.2)])
                .unwrap();
        let before = g.aim_now();
        g.retarget(&r, &B).unwrap();
        assert_eq!(retarget_old("trajectory.target_m", before), Some(0.01));
        assert_eq!(retarget_old("trajectory.max_velocity_m_per_s", before), Some(0.1));
        assert_eq!(g.aim_now(), (-0.02, [0.2, 1.0, 50.0]));
        assert_eq!(retarget_old("trajectory.amplitude_m", before), None);
    }

    #[test]
    fn the_generator_takes_a_change_after_the_last_ones_blend_only() {
        let p = TrajectoryParams::default();
        let mut g = crate::Generator::new(&p, T, &B);
        let (q, _) = tuned(&p, &B, T, [("trajectory.amplitude_m", 0.01)]).unwrap();
        let settled = g.retune(&q, 1000).unwrap();
        assert_eq!((settled, g.settled_tick()), (5000, 5000), "one period of 0.5 Hz");
        assert_eq!(g.retune(&q, 4999), Err(crate::RetuneRefused::Blending(5000)));
        let (r, _) = tuned(&q, &B, T, [("trajectory.frequency_hz", 1.0)]).unwrap();
        assert_eq!(g.retune(&r, 5000), Ok(5000 + 2000 * 2), "one period of the lower frequency");
        let before = g.sample(5000);
        assert_eq!(before, g.sample(5000), "random access");
        let sine = TrajectoryParams::Sine(SineParams {
            offset_m: 0.0,
            amplitude_m: 0.001,
            frequency_hz: 5.0,
            onset_periods: 2.0,
        });
        assert_eq!(g.retune(&sine, 20_000), Err(crate::RetuneRefused::OtherKind));
        let mut c = crate::Generator::new(&chirp(), T, &B);
        assert!(matches!(c.retune(&p, 10), Err(crate::RetuneRefused::NotTunable(_))));
    }

    /// A Ruckig move to 10 mm at v_max 0.1 m/s, a_max 1 m/s², j_max 50 m/s³.
    fn one_move() -> crate::RuckigParams {
        crate::RuckigParams {
            start_position_m: 0.0,
            max_velocity_m_per_s: 0.1,
            max_acceleration_m_per_s2: 1.0,
            max_jerk_m_per_s3: 50.0,
            waypoints: vec![crate::Waypoint {
                position_m: 0.01,
                velocity_m_per_s: 0.0,
                acceleration_m_per_s2: 0.0,
                dwell_s: 0.0,
            }],
            smoothing_s: 0.004,
        }
    }

    fn chirp() -> TrajectoryParams {
        TrajectoryParams::Chirp(ChirpParams {
            offset_m: 0.0,
            amplitude_m: 0.001,
            from_hz: 1.0,
            to_hz: 20.0,
            sweep_s: 4.0,
            onset_periods: 2.0,
            lead_s: 0.0,
            tail_s: 0.5,
        })
    }
}
