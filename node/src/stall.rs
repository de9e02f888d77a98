//! Lockstep's lossless sends and a subscriber whose buffer stays full: the logger (or
//! another follower) has taken no sample for `logger.stall_ms`. As with the plant's
//! silence ([`crate::silence_is_death`]), the host is asked why: a process that is gone or
//! stopped is lost and the run ends at 0 V naming it; one that still runs is starved of CPU
//! (a busy host, a follower in the background class) and is waited for — a busy host slows
//! a lockstep run down — up to [`crate::ALIVE_SILENCE_FACTOR`] limits (40 s at the default
//! 2 s): a send held that long while every peer runs is held by a hung one (a deadlock, a
//! dead disk), and the run ends as for a lost one. A stop signal ends every wait at once.
//! Pure: the caller passes the time waited and what the host says of each peer.
use std::sync::atomic::{AtomicU32, Ordering};

use hil_interfaces::{ServiceId, Stalled};

use crate::Liveness;

/// What a send stalled on a full subscriber for `waited_ns` does (limit `limit_ns`), given
/// whether this process is stopping and the [`Liveness`] of every peer that may be the
/// subscriber. Returns the verdict and, when one is lost, which peer and how.
pub fn stalled_send_verdict(
    waited_ns: u64,
    limit_ns: u64,
    stopping: bool,
    peers: impl IntoIterator<Item = (ServiceId, Liveness)>,
) -> (Stalled, Option<(ServiceId, Liveness)>) {
    if stopping {
        return (Stalled::Discard, None);
    }
    if waited_ns < limit_ns {
        return (Stalled::Wait, None);
    }
    // the subscriber is not known by port; any peer the host cannot vouch for is the one
    match peers.into_iter().find(|(_, l)| *l != Liveness::Alive) {
        Some(lost) => (Stalled::GiveUp, Some(lost)),
        // every peer runs, but the send has waited past the starved bound: a hung
        // subscriber, the logger most likely (the one that must take every sample)
        None if crate::silence_is_death(waited_ns, limit_ns, Liveness::Alive) => {
            (Stalled::GiveUp, Some((ServiceId::Logger, Liveness::Alive)))
        }
        None => (Stalled::Wait, None),
    }
}

/// The process ids of a run's services, from their [`hil_interfaces::Ready`]
/// announcements (lock-free: read by the back-pressure handlers), and the peer a stalled
/// send gave up, if one was.
#[derive(Debug, Default)]
pub struct PeerTable {
    pids: [AtomicU32; 4],
    lost: AtomicU32,
}

impl PeerTable {
    fn slot(id: ServiceId) -> usize {
        id as usize - 1
    }

    /// Notes the pid a service announced.
    pub fn set(&self, id: ServiceId, pid: u32) {
        self.pids[Self::slot(id)].store(pid, Ordering::Relaxed);
    }

    /// The pid service `id` announced, if it has.
    pub fn pid(&self, id: ServiceId) -> Option<u32> {
        Some(self.pids[Self::slot(id)].load(Ordering::Relaxed)).filter(|p| *p != 0)
    }

    /// Every service but `me` that has announced itself, with its pid.
    pub fn others(&self, me: ServiceId) -> impl Iterator<Item = (ServiceId, u32)> + '_ {
        ServiceId::ALL.into_iter().filter(move |s| *s != me).filter_map(|s| self.pid(s).map(|p| (s, p)))
    }

    /// Records the peer a stalled send gave up (the first one stays).
    pub fn mark_lost(&self, id: ServiceId, how: Liveness) {
        let code = (id as u32) << 8 | how as u32;
        let _ = self.lost.compare_exchange(0, code, Ordering::Relaxed, Ordering::Relaxed);
    }

    /// The peer a stalled send gave up, and how the host saw it.
    pub fn lost(&self) -> Option<(ServiceId, Liveness)> {
        let code = self.lost.load(Ordering::Relaxed);
        let id = ServiceId::from_wire(code >> 8)?;
        let how = [Liveness::Alive, Liveness::Gone, Liveness::Stopped, Liveness::Unknown]
            .into_iter()
            .find(|l| *l as u32 == code & 0xff)?;
        Some((id, how))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const MS: u64 = 1_000_000;

    #[test]
    fn a_stalled_send_waits_for_a_starved_peer_and_gives_a_stopped_or_gone_one_up() {
        use Liveness::*;
        let alive = [(ServiceId::Controller, Alive), (ServiceId::Trajectory, Alive), (ServiceId::Logger, Alive)];
        // before the limit nothing is asked; a stop drops the sample at any time
        assert_eq!(stalled_send_verdict(1999 * MS, 2000 * MS, false, []), (Stalled::Wait, None));
        assert_eq!(stalled_send_verdict(MS, 2000 * MS, true, alive), (Stalled::Discard, None));
        // past the limit, every peer's process runs: starved, not lost — up to 20 limits
        assert_eq!(stalled_send_verdict(2000 * MS, 2000 * MS, false, alive), (Stalled::Wait, None));
        assert_eq!(stalled_send_verdict(40_000 * MS, 2000 * MS, false, alive), (Stalled::Wait, None));
        assert_eq!(
            stalled_send_verdict(40_001 * MS, 2000 * MS, false, alive),
            (Stalled::GiveUp, Some((ServiceId::Logger, Liveness::Alive))),
            "hung"
        );
        for how in [Stopped, Gone, Unknown] {
            let mut peers = alive;
            peers[2].1 = how;
            assert_eq!(
                stalled_send_verdict(2000 * MS, 2000 * MS, false, peers),
                (Stalled::GiveUp, Some((ServiceId::Logger, how))),
                "{how:?}"
            );
        }
    }

    #[test]
    fn the_peer_table_keeps_pids_and_the_first_lost_peer() {
        let t = PeerTable::default();
        assert_eq!(t.pid(ServiceId::Logger), None);
        t.set(ServiceId::Logger, 42);
        t.set(ServiceId::Plant, 7);
        assert_eq!(t.others(ServiceId::Plant).collect::<Vec<_>>(), vec![(ServiceId::Logger, 42)]);
        assert_eq!(t.lost(), None);
        t.mark_lost(ServiceId::Logger, Liveness::Stopped);
        t.mark_lost(ServiceId::Trajectory, Liveness::Gone);
        assert_eq!(t.lost(), Some((ServiceId::Logger, Liveness::Stopped)));
    }
}
