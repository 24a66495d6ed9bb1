//! The library's one error type. Every variant names the file, field or frame at fault.

use std::path::PathBuf;

/// Errors raised by the coudepth library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    // The OS error is in the message and deliberately not a `#[source]`: a printer of the
    // error chain (anyhow's `{:#}`) would print it twice.
    #[error("{path}: {cause}")]
    Io {
        /// The file at fault.
        path: PathBuf,
        /// The underlying I/O error.
        cause: std::io::Error,
    },
    /// An image could not be decoded or encoded.
    #[error("{path}: image error: {message}")]
    Image {
        /// The file at fault.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A configuration key or value is wrong.
    #[error("config: {key}: {message}")]
    Config {
        /// The dotted key at fault (e.g. `train.lr`), or the file.
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// A data file has the wrong content or shape.
    #[error("{path}: {message}")]
    Data {
        /// The file (or frame) at fault.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// An unknown name was given (domain, dataset, method...).
    #[error("unknown {what} '{name}' (known: {known})")]
    Unknown {
        /// What kind of name it is.
        what: &'static str,
        /// The name given.
        name: String,
        /// The names that would have been accepted.
        known: String,
    },
    /// The requested device cannot be used.
    #[error("device '{device}': {message}")]
    Device {
        /// The device string given.
        device: String,
        /// Why it cannot be used.
        message: String,
    },
    /// Tensors of the wrong shape were passed to a function.
    #[error("shape mismatch in {context}: {message}")]
    Shape {
        /// The function or step at fault.
        context: &'static str,
        /// Expected versus actual shapes.
        message: String,
    },
    /// A learner state holds NaN or infinite values and was not saved.
    #[error("refusing to save a non-finite state: {what}")]
    NonFinite {
        /// The first non-finite part (a weight, moment, anchor or tracker statistic), by name.
        what: String,
    },
    /// A run or state folder is locked by another process.
    #[error("{path} is in use by another coudepth process ({holder}); wait for it to end or use another folder")]
    Busy {
        /// The folder.
        path: PathBuf,
        /// Who holds it (`pid N`).
        holder: String,
    },
    /// An error from libtorch.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A training run diverged or produced a non-finite value.
    #[error("training: {0}")]
    Training(String),
}

/// Result alias for the library.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), cause: source }
    }
    /// A data error about `path`.
    pub fn data(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Data { path: path.into(), message: message.into() }
    }
    /// A config error about `key`.
    pub fn config(key: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config { key: key.into(), message: message.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_os_error_is_printed_once_in_the_error_chain() {
        let e = Error::io("/no/such/file", std::io::Error::from(std::io::ErrorKind::NotFound));
        // anyhow's `{:#}` prints the message and then every source: the OS message must appear once.
        let chain = anyhow_like(&e);
        assert!(chain.contains("/no/such/file"), "{chain}");
        let os = std::io::Error::from(std::io::ErrorKind::NotFound).to_string();
        assert_eq!(chain.matches(&os).count(), 1, "{chain}");
    }

    /// The message followed by each source, as anyhow's alternate form prints them.
    fn anyhow_like(e: &(dyn std::error::Error + 'static)) -> String {
        let mut out = e.to_string();
        let mut s = e.source();
        while let Some(x) = s {
            out.push_str(&format!(": {x}"));
            s = x.source();
        }
        out
    }
}
