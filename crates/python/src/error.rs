//! The engine's errors as Python exceptions, worded as `vla` words them.

use pyo3::create_exception;
use pyo3::PyErr;

create_exception!(
    vla,
    VlaError,
    pyo3::exceptions::PyValueError,
    "What the engine refused or could not do, with its one-line message (the text `vla` prints \
     after `error: `). A subclass of ValueError: almost every cause is an input, a file or a \
     checkpoint that is not what the engine takes."
);

/// Any engine error as a `VlaError` carrying the chain of causes on one line, outermost
/// first, as `vla` prints it (anyhow's `{:#}`) — less a cause whose text the message already
/// holds: `PolicyError`'s "invalid input: {0}" variants both show their source and return it
/// from `source()`, which `{:#}` then prints twice.
pub fn vla_error(error: impl Into<anyhow::Error>) -> PyErr {
    VlaError::new_err(one_line(&error.into()))
}

fn one_line(error: &anyhow::Error) -> String {
    let mut message = error.to_string();
    for cause in error.chain().skip(1) {
        let cause = cause.to_string();
        if !message.contains(&cause) {
            message.push_str(": ");
            message.push_str(&cause);
        }
    }
    message
}

/// A refusal of this module's own (an argument Python gave), with the same exception type.
pub fn input_error(message: impl Into<String>) -> PyErr {
    VlaError::new_err(message.into())
}
