//! The bare UDP round trip on loopback, the baseline of the DAQ bridge's figures: this
//! thread sends a trigger-sized datagram to an echo thread, which answers with a
//! sensor-frame-sized one; blocking sockets, no pacing, as the bridge's link in lockstep.
use std::net::UdpSocket;

use anyhow::Context;
use hil_interfaces::device::{SENSOR_FRAME_BYTES, TRIGGER_FRAME_BYTES};
use hil_runtime::monotonic_ns;

/// `n` round trips, in µs.
pub fn udp_baseline(n: u64) -> anyhow::Result<Vec<f64>> {
    let echo = UdpSocket::bind("127.0.0.1:0").context("UDP baseline socket")?;
    let ping = UdpSocket::bind("127.0.0.1:0").context("UDP baseline socket")?;
    let (echo_addr, ping_addr) = (echo.local_addr()?, ping.local_addr()?);
    let peer = std::thread::spawn(move || {
        let mut buf = [0u8; 64];
        let answer = [0u8; SENSOR_FRAME_BYTES];
        // an empty datagram ends the echo
        while let Ok(len) = echo.recv(&mut buf) {
            if len == 0 {
                break;
            }
            let _ = echo.send_to(&answer, ping_addr);
        }
    });
    let trigger = [1u8; TRIGGER_FRAME_BYTES];
    let mut buf = [0u8; SENSOR_FRAME_BYTES + 1];
    let mut rtt = Vec::with_capacity(n as usize);
    for i in 0..n + 100 {
        let t0 = monotonic_ns();
        ping.send_to(&trigger, echo_addr)?;
        ping.recv(&mut buf)?;
        if i >= 100 {
            // the first 100 warm the path
            rtt.push((monotonic_ns() - t0) as f64 / 1000.0);
        }
    }
    ping.send_to(&[], echo_addr)?;
    let _ = peer.join();
    Ok(rtt)
}
