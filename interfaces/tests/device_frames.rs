//! The device protocol against arbitrary datagrams: nothing panics, nothing malformed is
//! taken for a frame, and whatever decodes is a frame that encodes back to itself.
use hil_interfaces::device::*;
use proptest::prelude::*;

fn sensor() -> impl Strategy<Value = SensorFrame> {
    let si = (-1.0f64..1.0, 0.0f64..3e7, 0.0f64..3e7, -1.0f64..1.0).prop_map(|(x, p1, p2, v)| Channels::Si {
        position_m: x,
        p1_pa: p1,
        p2_pa: p2,
        velocity_m_per_s: v,
    });
    let counts =
        (any::<i32>(), any::<i32>(), any::<i32>()).prop_map(|(position, p1, p2)| Channels::Counts { position, p1, p2 });
    (any::<u64>(), any::<u32>(), any::<u64>(), prop_oneof![si, counts], prop::array::uniform4(-1e7f64..1e7)).prop_map(
        |(tick, status, device_time_ns, channels, truth)| SensorFrame { tick, status, device_time_ns, channels, truth },
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Random bytes: decode never panics; a frame it accepts re-encodes to a frame that
    /// decodes to the same value, with the length its kind has.
    #[test]
    fn random_datagrams_are_refused_or_are_frames(bytes in prop::collection::vec(any::<u8>(), 0..128)) {
        if let Ok(f) = decode(&bytes) {
            let mut buf = [0u8; MAX_FRAME_BYTES];
            let n = match f {
                Frame::Sensor(s) => s.encode(&mut buf),
                Frame::Command(c) => c.encode(&mut buf),
                Frame::Trigger(k) => encode_trigger(k, &mut buf),
            };
            prop_assert_eq!(n, bytes.len());
            prop_assert_eq!(decode(&buf[..n]), Ok(f));
        }
    }

    /// Random bytes behind a valid header: still never a panic, and only the exact length
    /// of the kind is ever accepted.
    #[test]
    fn a_valid_header_with_a_random_body_is_checked_for_length(
        kind in 1u16..=4, tail in prop::collection::vec(any::<u8>(), 0..112),
    ) {
        let mut bytes = Vec::from(MAGIC);
        bytes.extend_from_slice(&VERSION.to_le_bytes());
        bytes.extend_from_slice(&kind.to_le_bytes());
        bytes.extend_from_slice(&7u64.to_le_bytes());
        bytes.extend_from_slice(&tail);
        let want = match kind { 1 | 2 => SENSOR_FRAME_BYTES, 3 => COMMAND_FRAME_BYTES, _ => TRIGGER_FRAME_BYTES };
        match decode(&bytes) {
            Ok(_) => prop_assert_eq!(bytes.len(), want),
            Err(FrameError::Truncated { want: w, .. }) | Err(FrameError::Oversized { want: w, .. }) => {
                prop_assert_eq!(w, want);
                prop_assert_ne!(bytes.len(), want);
            }
            Err(FrameError::NonFinite) => prop_assert_eq!(bytes.len(), want),
            Err(e) => prop_assert!(false, "{e}"),
        }
    }

    /// A valid sensor frame round-trips; truncated at any length, or with any one byte of
    /// its magic, version or kind changed, it is refused.
    #[test]
    fn sensor_frames_round_trip_and_damaged_ones_are_refused(f in sensor(), cut in 0usize..96, at in 0usize..8, bit in 0u8..8) {
        let mut buf = [0u8; MAX_FRAME_BYTES];
        let n = f.encode(&mut buf);
        prop_assert_eq!(decode(&buf[..n]), Ok(Frame::Sensor(f)));
        prop_assert!(decode(&buf[..cut]).is_err());
        let mut bad = buf;
        bad[at] ^= 1 << bit;
        // bytes 6..8 may turn one sensor kind into the other (1 ↔ 2 differ in bits 0 and 1)
        if let Ok(Frame::Sensor(g)) = decode(&bad[..n]) {
            prop_assert!(at == 6 && bit <= 1 && g.tick == f.tick, "{g:?}");
        }
    }
}
