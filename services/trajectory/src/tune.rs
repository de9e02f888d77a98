//! A run-time change of the running profile (`hil tune trajectory.KEY=VALUE`) as new
//! [`TrajectoryParams`]: only keys of the running profile, named as in the scenario's
//! `[trajectory]`, and the result passes the scenario's own range checks (the stroke, the
//! sample rate, the valve's peak speed). Run once per request, off the tick: the tick only
//! samples the blend ([`crate::Generator::retune`]).
use crate::{MotionBounds, TrajectoryParams};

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
        TrajectoryParams::Ruckig(_) => Err("trajectory.kind = \"ruckig\": its target and limits change on line with \
             `hil target --domain D POSITION_M [--limits V,A,J]`, not with hil tune"
            .into()),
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
    let mut new = params.clone();
    let mut changes: Vec<Change> = Vec::new();
    for (key, value) in entries {
        let field = key.strip_prefix("trajectory.").unwrap_or("");
        let Some(slot) = keys.contains(&field).then(|| field_of(&mut new, field)).flatten() else {
            let list: Vec<String> = keys.iter().map(|k| format!("trajectory.{k}")).collect();
            return Err(format!(
                "unknown key {key}: the tunable keys of trajectory.kind = \"{}\" are {}",
                kind(params),
                list.join(", ")
            ));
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
        let chirp = TrajectoryParams::Chirp(ChirpParams {
            offset_m: 0.0,
            amplitude_m: 0.001,
            from_hz: 1.0,
            to_hz: 20.0,
            sweep_s: 4.0,
            onset_periods: 2.0,
            lead_s: 0.0,
            tail_s: 0.5,
        });
        let e = tuned(&chirp, &B, T, [("trajectory.amplitude_m", 0.002)]).unwrap_err();
        assert!(e.starts_with("trajectory.kind = \"chirp\" cannot change while running"), "{e}");
        let ruckig = TrajectoryParams::Ruckig(crate::RuckigParams {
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
        });
        assert!(tuned(&ruckig, &B, T, [("trajectory.max_velocity_m_per_s", 0.1)]).unwrap_err().contains("hil target"));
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
        let mut c = crate::Generator::new(&ruckig_free_chirp(), T, &B);
        assert!(matches!(c.retune(&p, 10), Err(crate::RetuneRefused::NotTunable(_))));
    }

    fn ruckig_free_chirp() -> TrajectoryParams {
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
