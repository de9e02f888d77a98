//! The logger core: the record of a run without any process around it. Samples of every
//! topic go into a [`Record`], which joins them by tick ([`Join`]), writes each row as soon as
//! it is final to a [`RowSink`] (`ticks.csv`: [`TicksCsv`]), accumulates the streaming
//! statistics ([`RunStats`]: tracking indices of eqs 31–33, timing histograms, gaps) and at
//! the end returns the [`Summary`] that becomes `summary.json`. The node crate feeds it from
//! iceoryx2; the launcher reads the summary back with the same types.

mod error;
mod join;
mod live;
mod mcap_out;
pub mod params;
mod pieces;
mod rebuild;
mod record;
mod room;
mod run_stats;
mod stats;
mod summary;
mod ticks_csv;
pub mod tuning;

pub use error::{disk_full, write_atomically, RecordError};
pub use join::{Join, Sample, Tick, TickTopic, MAX_PENDING_ROWS};
pub use live::Live;
pub use mcap_out::{read_message, McapEncoding, McapRecorder, TickFigures, CHANNELS, RUN_MCAP};
pub use pieces::{Pieces, PIECE_BYTES};
pub use rebuild::{rebuild, PARTIAL};
pub use record::{LoggerProcess, Record, RecordSpec};
pub use room::*;
pub use run_stats::RunStats;
pub use stats::{LatencyStats, Percentiles, RunLength, SequenceTracker, Tracking, TrackingIndices};
pub use summary::{
    end_reason_name, Failure, SampleCounts, ServiceReport, Summary, TimingSummary, TopicCounts, TrackingSummary,
};
pub use ticks_csv::{RowSink, TicksCsv, TicksRow, TICKS_CSV};
