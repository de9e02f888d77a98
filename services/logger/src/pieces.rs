//! A file written in pieces of at most [`PIECE_BYTES`] per system call.
//!
//! On a kernel without preemption (`preempt=none`, the default of many distribution and cloud
//! kernels) a SCHED_FIFO wake-up on a CPU waits until the task running there leaves the
//! kernel. A `write(2)` of a whole compressed chunk (a few hundred kB into the page cache)
//! is one such stretch; at T = 100 µs it delayed the loop's controller by hundreds of µs and
//! ended runs as `overrun`. A piece of 16 kB bounds the stretch at a few µs, for one more
//! system call per 16 kB.
use std::io::{self, Write};

/// The largest piece handed to the kernel in one call.
pub const PIECE_BYTES: usize = 16 << 10;

/// `W`, written at most [`PIECE_BYTES`] per call.
#[derive(Debug)]
pub struct Pieces<W: Write>(pub W);

impl<W: Write> Write for Pieces<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write(&buf[..buf.len().min(PIECE_BYTES)])
    }
    fn flush(&mut self) -> io::Result<()> {
        self.0.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Records the length of every call.
    struct Calls(Vec<usize>, Vec<u8>);
    impl Write for Calls {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.0.push(buf.len());
            self.1.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_long_write_reaches_the_file_whole_in_pieces() {
        let data: Vec<u8> = (0..100_000u32).map(|i| (i % 251) as u8).collect();
        let mut w = Pieces(Calls(vec![], vec![]));
        w.write_all(&data).unwrap();
        assert_eq!(w.0 .1, data);
        assert!(w.0 .0.iter().all(|&n| n <= PIECE_BYTES));
        assert_eq!(w.0 .0.len(), data.len().div_ceil(PIECE_BYTES));
    }
}
