//! How much disk a run's record takes, estimated before the run so that a folder without
//! room for it is refused up front instead of the disk filling in the middle of the run.
use crate::McapEncoding;

/// Bytes per tick of `ticks.csv`: 363 measured on the default scenario (29 columns in
/// shortest round-trip form); rounded up for longer numbers (a noisier or larger motion).
pub const TICKS_CSV_BYTES_PER_TICK: u64 = 420;
/// Bytes per tick of `run.mcap` in CDR, zstd-compressed: 373 measured on the default
/// scenario; rounded up for less compressible (noisier) streams.
pub const MCAP_CDR_BYTES_PER_TICK: u64 = 450;
/// Bytes per tick of `run.mcap` in JSON, zstd-compressed: 458 measured on the default
/// scenario; rounded up as the CDR figure.
pub const MCAP_JSON_BYTES_PER_TICK: u64 = 550;
/// What does not grow with the run: `report.html` (its plots are decimated to a fixed
/// number of points, about 340 kB), `summary.json`, `scenario.toml`, the files' headers.
pub const RECORD_FIXED_BYTES: u64 = 1 << 20;

/// The estimated size of the record of a run of `ticks` ticks, with `run.mcap` in `mcap`
/// (`None`: `logger.mcap = false`).
pub fn record_size_estimate_bytes(ticks: u64, mcap: Option<McapEncoding>) -> u64 {
    let per_tick = TICKS_CSV_BYTES_PER_TICK
        + match mcap {
            None => 0,
            Some(McapEncoding::Cdr) => MCAP_CDR_BYTES_PER_TICK,
            Some(McapEncoding::Json) => MCAP_JSON_BYTES_PER_TICK,
        };
    RECORD_FIXED_BYTES.saturating_add(per_tick.saturating_mul(ticks))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_grows_with_the_ticks_and_the_recordings() {
        let none = record_size_estimate_bytes(20_000, None);
        let cdr = record_size_estimate_bytes(20_000, Some(McapEncoding::Cdr));
        let json = record_size_estimate_bytes(20_000, Some(McapEncoding::Json));
        assert_eq!(none, RECORD_FIXED_BYTES + 20_000 * 420);
        assert!(none < cdr && cdr < json);
        assert_eq!(record_size_estimate_bytes(0, Some(McapEncoding::Cdr)), RECORD_FIXED_BYTES);
        assert_eq!(record_size_estimate_bytes(u64::MAX, None), u64::MAX, "saturates");
    }
}
