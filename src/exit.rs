//! The launcher's exit codes: [`hil_runtime::ExitStatus`], the one table of them every
//! process of the stack uses (docs/src/cli.md lists the same):
//!
//! | code | status     | `hil` ended because                                                   |
//! |------|------------|-----------------------------------------------------------------------|
//! | 0    | `Clean`    | the command completed                                                 |
//! | 1    | `Error`    | any other error (I/O, a port, internal)                               |
//! | 2    | `Invalid`  | the input was refused (a bad option, a scenario, gains predicted unstable) |
//! | 3    | `Fault`    | a run ended on a fault (or a gain check failed)                       |
//! | 4    | `DiskFull` | (a service's own: the logger's disk filled; the launcher names it)    |
//!
//! Errors are `anyhow`; only those marked [`Invalid`] become 2, every other one 1.
use std::process::ExitCode;

pub use hil_runtime::ExitStatus;

/// Input the user has to change: a bad option, a refused scenario, gains predicted unstable.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Invalid(pub String);

/// An [`Invalid`] error.
pub fn invalid(message: impl Into<String>) -> anyhow::Error {
    Invalid(message.into()).into()
}

/// The status an error ends the launcher with: [`ExitStatus::Invalid`] for an [`Invalid`]
/// anywhere in its chain of context, else [`ExitStatus::Error`].
pub fn status_of(e: &anyhow::Error) -> ExitStatus {
    if e.downcast_ref::<Invalid>().is_some() {
        ExitStatus::Invalid
    } else {
        ExitStatus::Error
    }
}

/// Prints `error: [context: ]…` for an error and maps it to its exit code ([`status_of`]).
pub fn code(context: Option<&str>, r: anyhow::Result<ExitCode>) -> ExitCode {
    r.unwrap_or_else(|e| {
        match context {
            Some(c) => eprintln!("error: {c}: {e:#}"),
            None => eprintln!("error: {e:#}"),
        }
        status_of(&e).into()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn only_invalid_input_is_2() {
        let as_u8 = |c: ExitCode| format!("{c:?}");
        let status = |s: ExitStatus| as_u8(s.into());
        assert_eq!(as_u8(code(None, Err(invalid("--durations")))), status(ExitStatus::Invalid));
        let wrapped = Err::<ExitCode, _>(invalid("bad")).context("compare");
        assert_eq!(as_u8(code(None, wrapped)), status(ExitStatus::Invalid));
        let io = std::fs::read("/nonexistent/dir/file").context("cannot read");
        assert_eq!(as_u8(code(None, io.map(|_| ExitCode::SUCCESS))), status(ExitStatus::Error));
        assert_eq!(as_u8(code(None, Ok(ExitStatus::Fault.into()))), as_u8(ExitCode::from(3)));
        assert_eq!(ExitStatus::Invalid.code(), 2);
    }
}
