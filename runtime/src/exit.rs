//! The exit statuses of every process of the stack — the launcher `hil` and the services it
//! starts — named once. A script that runs `hil` can rely on them:
//!
//! | code | [`ExitStatus`]            | meaning                                                 |
//! |------|---------------------------|---------------------------------------------------------|
//! | 0    | [`ExitStatus::Clean`]     | done: the run (or command) completed                    |
//! | 1    | [`ExitStatus::Error`]     | an error: I/O, a port, a peer missing, an internal one  |
//! | 2    | [`ExitStatus::Invalid`]   | refused input: fix the option or the scenario           |
//! | 3    | [`ExitStatus::Fault`]     | the run ended on a fault that was detected and reported |
//! | 4    | [`ExitStatus::DiskFull`]  | the logger's disk (or quota) filled up                  |
//! | 5    | [`ExitStatus::Stopped`]   | a service stopped by a signal before the run's end      |

/// How a process of the stack ended, as its exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ExitStatus {
    /// 0: everything completed as asked.
    Clean = 0,
    /// 1: an error the user cannot fix by changing the input — a file that cannot be
    /// written, a port that cannot be created, a peer that never showed up, an internal
    /// failure. The message printed before says which.
    Error = 1,
    /// 2: the input was refused before anything ran — a bad option, a scenario that does
    /// not validate, gains predicted unstable. Change the input and try again.
    Invalid = 2,
    /// 3: the run ended on a fault the stack detected and reported (a safety limit, a dead
    /// or silent peer, a device that fell silent); the valve was driven to 0 V.
    Fault = 3,
    /// 4: the logger could not write its record because the disk (or the quota) is full.
    DiskFull = 4,
    /// 5: a service other than the plant left on SIGINT, SIGTERM or SIGHUP before the plant
    /// announced the end of the run: the run ends without it (its peers name it). The plant's
    /// own stop is the run's end, 0; the launcher's `hil run` never exits 5.
    Stopped = 5,
}

impl ExitStatus {
    /// Every status, in the order of their codes.
    pub const ALL: [ExitStatus; 6] = [
        ExitStatus::Clean,
        ExitStatus::Error,
        ExitStatus::Invalid,
        ExitStatus::Fault,
        ExitStatus::DiskFull,
        ExitStatus::Stopped,
    ];

    /// The exit code.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The status of an exit code (as `std::process::ExitStatus::code` gives it), `None`
    /// for a code the stack does not use.
    pub fn from_code(code: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| i32::from(s.code()) == code)
    }
}

impl From<ExitStatus> for std::process::ExitCode {
    fn from(s: ExitStatus) -> Self {
        std::process::ExitCode::from(s.code())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_codes_are_those_documented() {
        let codes: Vec<u8> = ExitStatus::ALL.iter().map(|s| s.code()).collect();
        assert_eq!(codes, [0, 1, 2, 3, 4, 5]);
        assert_eq!(ExitStatus::DiskFull.code(), 4);
    }

    #[test]
    fn a_code_maps_back_to_its_status() {
        for s in ExitStatus::ALL {
            assert_eq!(ExitStatus::from_code(i32::from(s.code())), Some(s));
        }
        for unused in [-1, 6, 101, 137, 255, 256] {
            assert_eq!(ExitStatus::from_code(unused), None, "{unused}");
        }
    }

    #[test]
    fn it_becomes_the_process_exit_code() {
        let as_text = |c: std::process::ExitCode| format!("{c:?}");
        assert_eq!(as_text(ExitStatus::Fault.into()), as_text(std::process::ExitCode::from(3)));
        assert_eq!(as_text(ExitStatus::Clean.into()), as_text(std::process::ExitCode::SUCCESS));
    }
}
