//! Exit codes of the launcher, as the README lists them: 0 done, 2 invalid input (or gains
//! predicted unstable), 3 a run that ended on a fault, 1 any other error (I/O, internal).
//! Errors are `anyhow`; only those marked [`Invalid`] become 2.
use std::process::ExitCode;

/// Input the user has to change: a bad option, a refused scenario, gains predicted unstable.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Invalid(pub String);

/// An [`Invalid`] error.
pub fn invalid(message: impl Into<String>) -> anyhow::Error {
    Invalid(message.into()).into()
}

/// Prints `error: [context: ]…` for an error and maps it to its exit code.
pub fn code(context: Option<&str>, r: anyhow::Result<ExitCode>) -> ExitCode {
    r.unwrap_or_else(|e| {
        match context {
            Some(c) => eprintln!("error: {c}: {e:#}"),
            None => eprintln!("error: {e:#}"),
        }
        if e.downcast_ref::<Invalid>().is_some() {
            ExitCode::from(2)
        } else {
            ExitCode::from(1)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn only_invalid_input_is_2() {
        let as_u8 = |c: ExitCode| format!("{c:?}");
        assert_eq!(as_u8(code(None, Err(invalid("--durations")))), as_u8(ExitCode::from(2)));
        let wrapped = Err::<ExitCode, _>(invalid("bad")).context("compare");
        assert_eq!(as_u8(code(None, wrapped)), as_u8(ExitCode::from(2)));
        let io = std::fs::read("/nonexistent/dir/file").context("cannot read");
        assert_eq!(as_u8(code(None, io.map(|_| ExitCode::SUCCESS))), as_u8(ExitCode::from(1)));
        assert_eq!(as_u8(code(None, Ok(ExitCode::from(3)))), as_u8(ExitCode::from(3)));
    }
}
