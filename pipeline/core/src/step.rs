//! A failed step of a longer job (assembling a rig, running a benchmark): what was being done,
//! and the error that stopped it, so that the message names both without a catch-all error
//! crate in the libraries.

use std::error::Error;

/// What was being done, and why it failed.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {source}")]
pub struct StepError {
    /// The step, naming its file, device or key.
    pub what: String,
    /// The cause.
    #[source]
    pub source: Box<dyn Error + Send + Sync>,
}

/// Something a step needed was not there.
#[derive(Debug, thiserror::Error)]
#[error("not there")]
pub struct Missing;

/// Name the step a fallible call was part of.
pub trait Context<T> {
    /// With a fixed description.
    fn context(self, what: &str) -> Result<T, StepError>;
    /// With a description made only on failure.
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T, StepError>;
}

impl<T, E: Error + Send + Sync + 'static> Context<T> for Result<T, E> {
    fn context(self, what: &str) -> Result<T, StepError> {
        self.with_context(|| what.to_string())
    }

    fn with_context(self, what: impl FnOnce() -> String) -> Result<T, StepError> {
        self.map_err(|e| StepError {
            what: what(),
            source: Box::new(e),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context(self, what: &str) -> Result<T, StepError> {
        self.ok_or(Missing).context(what)
    }

    fn with_context(self, what: impl FnOnce() -> String) -> Result<T, StepError> {
        self.ok_or(Missing).with_context(what)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_names_what_and_why() {
        let e = "x".parse::<u32>().context("reading the count").unwrap_err();
        assert_eq!(
            e.to_string(),
            "reading the count: invalid digit found in string"
        );
        assert!(e.source().is_some());
        let e = None::<u8>.with_context(|| "the path".into()).unwrap_err();
        assert_eq!(e.to_string(), "the path: not there");
    }
}
